# python -m bevpr.evaluate ckpt_path=<run>/checkpoints/best.ckpt [split=test|val] [data.* / datamodule.* overrides]
# The model, data and radii come from the config saved inside the checkpoint; data.* and datamodule.* keys given
# here are merged into it as typed (data.seed=7 data.rig=nclt_like data.test.queries=[query,night]); a key the
# checkpoint's config lacks needs +. Writes <split>_metrics.json, <split>_summary.json, <split>_queries.csv.
defaults:
  - trainer: cpu
  - _self_

ckpt_path: ???
split: test                # test | val
cpu_allocator: reuse       # reuse | system (bevpr.allocator): this process's malloc thresholds, not the model's
data: {}                   # merged into the checkpoint's data config
datamodule:
  num_workers: 2
  eval_batch_size: 32
callbacks:
  recall:
    _target_: bevpr.evaluation.callbacks.RecallCallback
    n_values: [1, 5, 10, 25]
    radii: [2.0, 5.0, 10.0, 20.0]
    revisit_radius: null   # null: the (merged) data.revisit_radius
    csv_top_k: 10
    grid_queries: 0

paths:
  output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: evaluate            # pinned: the log file is evaluate.log however bevpr is started
    chdir: false
