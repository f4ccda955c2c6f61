# Default: CPU, one process. The default run is sized for <= 15 min on 2 cores.
_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 3                    # the default synthetic run (tiny backbone, deformable + DFT): 4-6 min on 2 cores (docs/performance.md)
max_time: null                   # DD:HH:MM:SS cap on training (then the best checkpoint is tested); a cap makes the
                                 # result depend on machine speed, so the default trains a fixed number of epochs
precision: ${oc.select:precision,32-true}   # = the top-level `precision` (conf/train.yaml), resolved before the trainer is built; the model autocasts itself too
log_every_n_steps: 5
num_sanity_val_steps: 0
check_val_every_n_epoch: 1
use_distributed_sampler: false   # the pair sampler shards itself; eval loaders use DistributedSampler
deterministic: false
benchmark: false
gradient_clip_val: 1.0           # total-norm clipping of every step's gradient (docs/design.md "Gradient clipping");
                                 # null: none, as in the paper and in every study (they pin it)
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
enable_model_summary: true
default_root_dir: ${paths.output_dir}
