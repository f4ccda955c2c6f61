# Metric 3-DoF pose from the Cartesian BEV (bevpr.inference.pose): yaw hypotheses from the polar correlation,
# then alternating yaw (about the common origin) and sub-cell translation (phase correlation, upsampled).
# The estimator's settings default to bevpr.inference.pose.PoseConfig (${pose_default:...}): the one place
# where they are set (chosen on val: experiments/localization_results.md), shared with the Python API.
# Override them as usual, e.g. pose.fuse_radius_m=0 (no candidate fusion) or pose.whiten=1.
enabled: true
rerank: true              # order the top-k candidates by their BEV correlation peak
bev_dims: 8               # map BEVs keep this many principal channels (float16; 16 KB a place at 32 x 32)
yaw_hypotheses: ${pose_default:yaw_hypotheses}  # polar-correlation peaks tried per candidate (2 catches 180-degree ambiguities)
upsample: ${pose_default:upsample}              # translation peak resolution before the parabola: 1/upsample cell
window_taper: ${pose_default:window_taper}      # radial raised-cosine window: taper over this fraction of the radius
whiten: ${pose_default:whiten}                  # cross-power normalization exponent (1: pure phase correlation; 0: plain correlation)
iterations: ${pose_default:iterations}          # rounds of (yaw about the common origin, translation)
num_rings: ${pose_default:num_rings}            # rings of the polar resampling for the yaw steps
fuse_radius_m: ${pose_default:fuse_radius_m}    # position and heading = peak-weighted mean of the candidates within this radius of the chosen one (0: off)
fuse_beta: ${pose_default:fuse_beta}            # weight exp(fuse_beta * (peak - chosen peak))
translation_gain: ${pose_default:translation_gain}  # factors on the estimated shift (forward, left); fitted on val with calibrate_gain
calibrate_gain: false     # with confidence.calibrate_region: fit translation_gain there first
bev_grid_size: ${pose_default:bev_grid_size}    # cells per side of the pose BEV (null: the encoder's; vanilla can render a finer grid with its weights, e.g. 64: 1 m cells)
bev_source: ${pose_default:bev_source}          # image: the encoder's visual BEV; lidar: a training-free raster of the scan (LiDAR models; any bev_grid_size)
