# Channel reduction (circular 3x3 conv) + 2D DFT magnitude, centred 16x16 crop: 256-d, rotation invariant.
_target_: bevpr.models.aggregators.DFTHead
in_channels: ${oc.select:fusion.out_channels,${encoder.out_channels}}   # the fused channels, else the encoder's
reduced_channels: 1
crop: 16
