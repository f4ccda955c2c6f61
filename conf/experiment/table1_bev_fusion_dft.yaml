# @package _global_
# Paper Table I, row 'BEV (Fusion), DFT': deformable visual BEV + LiDAR polar BEV (middle fusion), DFT (same model as table2_deformable_fusion).
# python -m bevpr.train +experiment=table1_bev_fusion_dft [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: lidar

paths:
  root: outputs/experiments/table1_bev_fusion_dft
