# Default aggregator for encoder=panorama (train.yaml picks aggregator=by_encoder_${encoder}); override with aggregator=gem|dft.
defaults:
  - gem
