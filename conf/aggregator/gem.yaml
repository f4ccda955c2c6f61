# GeM pooling (p=3) over polar-BEV cells or panorama pixels, L2-normalized.
_target_: bevpr.models.aggregators.GeMHead
in_channels: ${fusion.out_channels}
p: 3.0
learn_p: false
