# @package _global_
# Paper Table II, Vision-LiDAR fusion part, row 'Vanilla (Ours)': vanilla BEV + LiDAR polar BEV (middle fusion), DFT.
# python -m bevpr.train +experiment=table2_vanilla_fusion [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: vanilla
  - override /aggregator: dft
  - override /fusion: lidar

paths:
  root: outputs/experiments/table2_vanilla_fusion
