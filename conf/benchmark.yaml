# python -m bevpr.benchmark ckpt_path=<run>/checkpoints/best.ckpt [sessions=[query,night]] [towns=[7]] [rigs=[nclt_like]]
# Evaluates a checkpoint (no retraining) on every held-out session of its world, on held-out towns (another
# data.seed) and on other rig presets in the first held-out town; prints one table, writes benchmark.json/.md.
# data.* / datamodule.* overrides are merged into the checkpoint's config for every suite (as bevpr.evaluate).
defaults:
  - trainer: cpu
  - _self_

ckpt_path: ???
sessions: null             # query sessions of the checkpoint's world; null: every session but the test database
towns: [7]                 # data.seed of held-out towns (synthetic world)
town_sessions: [query]     # query sessions evaluated in each held-out town
rigs: [nclt_like]          # rig presets (bevpr.data.synthetic.rigs) evaluated in the first held-out town
metrics: [R@1, R@5, R@1%, R@1_at_5m]   # columns of the printed table (all recalls are in the JSON)
data: {}
datamodule:
  num_workers: 2
  eval_batch_size: 32
callbacks:
  recall:
    _target_: bevpr.evaluation.callbacks.RecallCallback
    n_values: [1, 5, 10, 25]
    radii: [2.0, 5.0, 10.0, 20.0]
    revisit_radius: null
    csv_top_k: 10
    grid_queries: 0

paths:
  output_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/benchmark/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: benchmark            # pinned: the log file is benchmark.log however bevpr is started
    chdir: false
