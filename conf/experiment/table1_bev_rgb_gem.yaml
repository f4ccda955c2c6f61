# @package _global_
# Paper Table I, row 'BEV (RGB), GeM': deformable BEV, GeM over the polar BEV cells (rotation invariant, loses layout).
# python -m bevpr.train +experiment=table1_bev_rgb_gem [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: gem
  - override /fusion: none

paths:
  root: outputs/experiments/table1_bev_rgb_gem
