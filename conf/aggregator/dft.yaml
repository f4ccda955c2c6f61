# Channel reduction (circular 3x3 conv) + 2D DFT magnitude, centred 16x16 crop: 256-d, rotation invariant.
_target_: bevpr.models.aggregators.DFTHead
in_channels: ${fusion.out_channels}
reduced_channels: 1
crop: 16
