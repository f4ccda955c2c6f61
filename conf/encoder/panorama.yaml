# Panorama-GeM baseline: the equirectangular panorama through the backbone, 1x1 projection, GeM.
# train.yaml's default aggregator is by_encoder_${encoder}: gem for this encoder.

_target_: bevpr.models.encoders.panorama.PanoramaEncoder
in_channels: ${backbone.out_channels}
out_channels: 256        # descriptor dimension
panorama_size: [64, 256]   # Hp, Wp of the equirectangular panorama built by the data pipeline (CPU-sized default; paper: 160x768 NCLT)
