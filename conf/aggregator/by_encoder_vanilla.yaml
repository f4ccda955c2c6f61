# Default aggregator for encoder=vanilla (train.yaml picks aggregator=by_encoder_${encoder}); override with aggregator=gem|dft.
defaults:
  - dft
