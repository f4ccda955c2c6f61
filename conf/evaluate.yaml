# python -m bevpr.evaluate ckpt_path=<run>/checkpoints/best.ckpt [split=test|val] [data overrides ...]
# The model, data and radii come from the config saved inside the checkpoint; keys given here
# (datamodule.*, data.root, trainer) override it.
defaults:
  - trainer: cpu
  - _self_

ckpt_path: ???
split: test                # test | val
data: {}                   # e.g. data.root=/other/place (merged into the checkpoint's data config)
datamodule:
  num_workers: 2
  eval_batch_size: 32
callbacks:
  recall:
    _target_: bevpr.evaluation.callbacks.RecallCallback
    n_values: [1, 5, 10, 25]
    radii: [2.0, 5.0, 10.0, 20.0]
    csv_top_k: 10
    grid_queries: 0
    output_dir: ${paths.output_dir}

paths:
  output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
