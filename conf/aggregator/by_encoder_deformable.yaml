# Default aggregator for encoder=deformable (train.yaml picks aggregator=by_encoder_${encoder}); override with aggregator=gem|dft.
defaults:
  - dft
