# torchvision resnet50, random init unless pretrained weights are in the local torch cache (or weights_path).
_target_: bevpr.models.backbones.ImageBackbone
name: resnet50
out_stage: 3          # keep stages 1..3 (stride 16) ...
fuse_previous: true   # ... fused with stage 2: features at stride 8 (as the paper's release)
out_channels: ${model.bev_channels}
pretrained: false
weights_path: null
