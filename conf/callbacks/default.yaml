# Each entry is instantiated (null entries are skipped): callbacks.<name>=null removes one.
checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/R@1
  mode: max
  save_last: false
  save_top_k: 1
  auto_insert_metric_name: false
last:   # last.ckpt after every epoch (ckpt_path=last resumes from it)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
recall:
  _target_: bevpr.evaluation.callbacks.RecallCallback
  n_values: [1, 5, 10, 25]
  radii: [2.0, 5.0, 10.0, 20.0]
  revisit_radius: ${data.revisit_radius}
  csv_top_k: 10
  grid_queries: 8
  yaw_error: true
  max_polar_mb: 1024
  output_dir: ${paths.output_dir}
data_wait:
  _target_: bevpr.evaluation.callbacks.DataWaitMonitor
  output_dir: ${paths.output_dir}
progress:
  _target_: lightning.pytorch.callbacks.RichProgressBar
  leave: true
summary:
  _target_: lightning.pytorch.callbacks.RichModelSummary
  max_depth: 2
