# No fusion: the visual polar BEV (or the panorama descriptor) alone; no LiDAR is loaded.
_target_: null
mode: none
needs_lidar: false                 # read by the DataModule (through the model): load scans or not
out_channels: ${encoder.out_channels}
