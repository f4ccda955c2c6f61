# hydra/launcher=slurm: submitit SLURM launcher (pip install -e '.[slurm]') with bevpr's defaults,
# one GPU per run; e.g. python -m bevpr.train -m hydra/launcher=slurm trainer=gpu seed=1,2,3
# (hydra/launcher=submitit_slurm gives the plugin's plain defaults).
defaults:
  - submitit_slurm
  - _self_
timeout_min: 240
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 48
partition: null
