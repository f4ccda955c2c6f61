# Multi-GPU, one process per device; BatchNorm statistics synchronized.
defaults:
  - gpu
  - _self_
devices: auto
strategy: ddp
sync_batchnorm: true
