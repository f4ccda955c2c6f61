# Polar pillars (default LiDAR encoder of fusion=lidar; pure PyTorch, trains on CPU): points ->
# cylindrical cells on exactly the visual polar grid -> per-point MLP -> scatter-max -> height
# compression -> polar convs (circular along sectors) -> polar BEV (B, out_channels, R, S).
_target_: bevpr.models.lidar.polar_pillars.PolarPillarsEncoder
num_rings: ${model.num_rings}
num_sectors: ${model.num_sectors}
bev_range: ${data.bev_range}        # radius of the polar disc, metres (same as the visual BEV)
z_range: ${data.z_range}            # body-frame heights kept, metres
num_heights: 8                      # height bins before height compression
point_channels: [16, 32]            # per-point MLP widths (the last is the per-cell feature size)
out_channels: ${model.bev_channels} # 128 LiDAR + 128 visual channels in the paper
hidden_channels: 64                 # height compression and 3x3 blocks (then 1x1 to out_channels)
num_blocks: 1                       # 3x3 polar conv blocks after height compression (CPU budget)
intensity_scale: ${oc.select:data.intensity_scale,1.0}
