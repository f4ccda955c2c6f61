# Metric 3-DoF pose from the Cartesian BEV (bevpr.inference.pose): yaw hypotheses from the polar correlation,
# then alternating yaw (about the common origin) and sub-cell translation (phase correlation, upsampled).
enabled: true
rerank: true              # order the top-k candidates by their BEV correlation peak
bev_dims: 8               # map BEVs keep this many principal channels (float16; 16 KB a place at 32 x 32)
yaw_hypotheses: 1         # polar-correlation peaks tried per candidate (2 catches 180-degree ambiguities, +25% time)
upsample: 10              # translation peak resolution before the parabola: 1/upsample cell
window_taper: 0.3         # radial raised-cosine window: taper over this fraction of the radius
whiten: 0.5               # cross-power normalization exponent (1: pure phase correlation; 0: plain correlation)
iterations: 1             # rounds of (yaw about the common origin, translation)
num_rings: 16             # rings of the polar resampling for the yaw steps
fuse_radius_m: 1.5        # position (and heading) = peak-weighted mean of the candidates within this radius of the chosen one (0: off)
fuse_beta: 50.0           # weight exp(fuse_beta * (peak - chosen peak)); radius and beta chosen on val
translation_gain: [1.0, 1.0]  # factors on the estimated shift (forward, left); fitted on val with calibrate_gain
calibrate_gain: false     # with confidence.calibrate_region: fit translation_gain there first (off: on val it raised the median error)
