# Temporal filter over consecutive query frames (bevpr.inference.sequence): a forward HMM over the top-k
# candidates of the last `window` frames; needs metric poses (pose=bev).
enabled: true
window: 3                 # frames (causal: this one and the window - 1 before it); window, sigma, weight chosen on val
motion_sigma_m: 2.0       # metres: spread of the distance between consecutive frames' poses
peak_weight: 100.0        # log-emission per unit of BEV correlation peak
distance_weight: 0.0      # log-emission per unit of descriptor distance (subtracted)
floor: 0.05               # uniform share of the transition (recovery from a wrong track)
max_gap_s: 2.0            # a longer gap between frames restarts the filter
