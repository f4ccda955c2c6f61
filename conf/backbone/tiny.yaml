# A small CNN (4 conv stages) for tests and quick CPU runs.
_target_: bevpr.models.backbones.ImageBackbone
name: tiny
out_stage: 3
fuse_previous: true
out_channels: ${model.bev_channels}
pretrained: false
weights_path: null
