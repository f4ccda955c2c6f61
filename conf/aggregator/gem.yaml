# GeM pooling (p=3) over polar-BEV cells or panorama pixels, L2-normalized.
_target_: bevpr.models.aggregators.GeMHead
in_channels: ${oc.select:fusion.out_channels,${encoder.out_channels}}   # the fused channels, else the encoder's
p: 3.0
learn_p: false
