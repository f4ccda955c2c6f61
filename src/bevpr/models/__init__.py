"""Models: backbones, encoders (panorama, vanilla BEV, deformable BEV), LiDAR, fusion, aggregators, yaw."""
