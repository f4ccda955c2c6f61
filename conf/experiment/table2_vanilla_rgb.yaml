# @package _global_
# Paper Table II (VPR results), row 'Vanilla (Ours)', multi-view RGB: voxel projection BEV (Eq. 1), DFT.
# python -m bevpr.train +experiment=table2_vanilla_rgb [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: vanilla
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/table2_vanilla_rgb
