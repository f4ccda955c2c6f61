# CPU data-parallel: 2 processes on this machine, gloo, fp32 (tests run `trainer=ddp_cpu debug=fast`; on a
# many-core CPU node, raise devices). Lightning relaunches the command once per extra process and gives each
# cores / devices torch threads. trainer=ddp is the multi-GPU preset.
defaults:
  - cpu
  - _self_
accelerator: cpu
devices: 2
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
sync_batchnorm: false   # SyncBatchNorm is CUDA-only; DDP broadcasts rank 0's BatchNorm buffers every step
precision: 32-true
