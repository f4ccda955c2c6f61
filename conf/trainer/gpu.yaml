defaults:
  - cpu
  - _self_
accelerator: gpu
devices: 1
max_epochs: 30
precision: ${oc.select:precision,32-true}   # precision=auto: bf16-mixed where torch.cuda.is_bf16_supported(), else 16-mixed
max_time: null
benchmark: true
