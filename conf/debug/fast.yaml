# @package _global_
# debug=fast: the whole loop (train, validation with Recall@N, test) on the tiny synthetic world with
# the tiny backbone, in well under 2 minutes on 2 CPU cores. Tests and CI use it.
defaults:
  - override /backbone: tiny

data:
  world:
    size: tiny
model:
  bev_channels: 32
datamodule:
  batch_size: 8
  eval_batch_size: 32
  num_workers: 0
  panorama_size: [32, 128]
trainer:
  max_epochs: 2
  max_time: null
  log_every_n_steps: 2
  enable_model_summary: false
callbacks:
  recall:
    grid_queries: 4
  progress: null
  summary: null
