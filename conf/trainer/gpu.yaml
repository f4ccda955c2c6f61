defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
max_epochs: 30
precision: 16-mixed
max_time: null
benchmark: true
