# @package _global_
# Paper Table II, row 'Deformable (Ours)', multi-view RGB: deformable spatial cross-attention BEV, DFT. Its test/yaw_err_p25|p50|p75 is Table IV 'Deformable-RGB'.
# python -m bevpr.train +experiment=table2_deformable_rgb [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/table2_deformable_rgb
