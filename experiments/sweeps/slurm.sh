#!/usr/bin/env bash
# All paper experiments on a SLURM cluster, one GPU job per run, through Hydra's submitit launcher
# (pip install -e '.[slurm]'). hydra/launcher=slurm is bevpr's preset (conf/hydra/launcher/slurm.yaml: 1 GPU,
# 8 CPUs, 48 GB, 4 h); hydra/launcher=submitit_slurm gives the plugin's plain defaults. Set the partition:
#   PARTITION=gpu experiments/sweeps/slurm.sh data=nclt backbone=resnet50 backbone.pretrained=true
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-python}
SEEDS=${SEEDS:-0,1,2}
LAUNCH=(hydra/launcher=slurm trainer=gpu hydra.launcher.partition="${PARTITION:-null}"
        hydra.launcher.timeout_min="${TIMEOUT_MIN:-240}" datamodule.num_workers="${WORKERS:-8}")
for exp in table1_panorama_rgb table1_bev_rgb_gem table1_bev_rgb_dft table1_panorama_fusion table1_bev_fusion_gem \
           table1_bev_fusion_dft table2_vanilla_rgb table2_deformable_rgb table2_vanilla_fusion table2_deformable_fusion; do
  "$PY" -m bevpr.train -m +experiment="$exp" seed="$SEEDS" "${LAUNCH[@]}" "$@" &
done
"$PY" -m bevpr.train -m +experiment=backbone_ablation seed="$SEEDS" backbone.pretrained=true "${LAUNCH[@]}" "$@" &
wait   # the launcher blocks until its jobs finish; the sweeps above are submitted in parallel
