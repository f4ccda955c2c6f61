# Panorama-GeM baseline: the equirectangular panorama through the backbone, 1x1 projection, GeM.
# train.yaml's default aggregator is by_encoder_${encoder}: gem for this encoder.

_target_: bevpr.models.encoders.panorama.PanoramaEncoder
in_channels: ${backbone.out_channels}
out_channels: 256        # descriptor dimension
# The panorama's size is a data-pipeline setting: datamodule.panorama_size (paper: [160, 768] on NCLT).
