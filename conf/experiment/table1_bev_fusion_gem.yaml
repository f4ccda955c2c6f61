# @package _global_
# Paper Table I, row 'BEV (Fusion), GeM': deformable visual BEV + LiDAR polar pillars fused per polar cell (middle fusion), GeM.
# python -m bevpr.train +experiment=table1_bev_fusion_gem [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: gem
  - override /fusion: lidar

paths:
  root: outputs/experiments/table1_bev_fusion_gem
