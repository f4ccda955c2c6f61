# @package _global_
# Paper Sec. V-F "Backbone ablation" (Fig. backbone): the paper's method (deformable BEV + DFT) with each image
# backbone, RGB-only and with LiDAR middle fusion; everything else fixed. A multirun sweeps the grid below:
#   python -m bevpr.train -m +experiment=backbone_ablation seed=0,1,2        (4 backbones x 2 fusions x 3 seeds)
# A single run (no -m) trains the defaults (resnet18, fusion=none). Pretrained ImageNet weights:
# backbone.pretrained=true (from the local torch cache, or backbone.weights_path=...).
defaults:
  - override /encoder: deformable
  - override /aggregator: dft
  - override /fusion: none

paths:
  root: outputs/experiments/backbone_ablation

hydra:
  sweeper:
    params:
      backbone: resnet18,resnet34,resnet50,efficientnet_b0
      fusion: none,lidar
