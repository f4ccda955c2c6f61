# @package _global_
# Paper Table II, Vision-LiDAR fusion part, row 'Deformable (Ours)': deformable BEV + LiDAR polar BEV, DFT. Its test/yaw_err_* is Table IV 'Deformable-Fusion'.
# python -m bevpr.train +experiment=table2_deformable_fusion [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: lidar

paths:
  root: outputs/experiments/table2_deformable_fusion
