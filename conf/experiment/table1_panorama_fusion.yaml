# @package _global_
# Paper Table I, row 'Panorama (Fusion), GeM': panorama GeM + LiDAR range-image GeM, late fusion (128 + 128 = 256-d, MinkLoc++ style).
# python -m bevpr.train +experiment=table1_panorama_fusion [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: panorama
  - override /aggregator: gem
  - override /fusion: late

paths:
  root: outputs/experiments/table1_panorama_fusion
