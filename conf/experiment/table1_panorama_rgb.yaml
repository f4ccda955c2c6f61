# @package _global_
# Paper Table I (representation), row 'Panorama (RGB), GeM': equirectangular panorama -> CNN -> GeM, 256-d.
# python -m bevpr.train +experiment=table1_panorama_rgb [data=nclt|oxford ...]   (experiments/README.md)
defaults:
  - override /encoder: panorama
  - override /aggregator: gem
  - override /fusion: none

paths:
  root: outputs/experiments/table1_panorama_rgb
