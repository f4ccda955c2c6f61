# @package _global_
# Paper Table I, row 'BEV (RGB), DFT': deformable BEV, DFT magnitude of the polar BEV (the paper's method; same model as table2_deformable_rgb).
# python -m bevpr.train +experiment=table1_bev_rgb_dft [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/table1_bev_rgb_dft
