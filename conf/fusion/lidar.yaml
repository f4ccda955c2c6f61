# Middle fusion (paper V-D): the LiDAR encoder (lidar= group, default polar_pillars) gives a polar BEV on
# exactly the visual polar grid; visual and LiDAR features are concatenated per cell (128 + 128 channels
# by default) and the same aggregator describes the fused BEV. Needs encoder=vanilla|deformable.
# Per-branch descriptors ("visual", "lidar") come with the model output for per-branch recall.
_target_: bevpr.models.fusion.MiddleFusion
lidar_encoder: ${lidar}
visual_channels: ${encoder.out_channels}
lidar_channels: ${lidar.out_channels}
out_channels: ${add:${encoder.out_channels},${lidar.out_channels}}
