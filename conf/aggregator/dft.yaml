# Channel reduction (circular 3x3 conv) + 2D DFT magnitude, centred 16x16 crop: 256-d, rotation invariant.
_target_: bevpr.models.aggregators.DFTHead
in_channels: ${oc.select:fusion.out_channels,${encoder.out_channels}}   # the fused channels, else the encoder's
reduced_channels: 1
crop: 16
centre: ${model.spectrum_centring}   # subtract the mean magnitude spectrum before the L2 normalization (running
                        # mean at evaluation). Without it the 3-epoch recipe collapsed on some seeds: every
                        # descriptor parallel to the shared DC term (docs/design.md "Spectrum centring")
