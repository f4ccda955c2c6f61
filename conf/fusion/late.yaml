# Late fusion (paper Table I "Panorama (Fusion)", MinkLoc++ style): a LiDAR range image through a small
# CNN + GeM and the panorama descriptor, each 128-d and L2-normalized, concatenated (256-d).
# Needs encoder=panorama:  python -m bevpr.train encoder=panorama fusion=late
_target_: bevpr.models.fusion.LateFusion
visual_dim: ${encoder.out_channels}  # GeM keeps the panorama encoder's channels; projected to branch_dim
branch_dim: 128
out_channels: ${encoder.out_channels} # what the aggregator (GeM) receives: unchanged
use_lidar_origin: true                # project around T_body_lidar's position when the batch has it
range_image:
  rows: 32
  cols: 512
  fov_deg: [-25.0, 15.0]              # vertical field of view of the projection, degrees
  max_range: 80.0                     # metres; farther points are dropped
  channels: [32, 64, 128]
  z_scale: 0.1
  intensity_scale: ${oc.select:data.intensity_scale,1.0}
