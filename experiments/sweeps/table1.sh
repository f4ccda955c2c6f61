#!/usr/bin/env bash
# Paper Table I (representation x aggregation, RGB and fusion) on the synthetic world, 3 seeds each, then the
# localization of the test queries with each run's best checkpoint.  Usage: experiments/sweeps/table1.sh [extra overrides]
#   e.g. experiments/sweeps/table1.sh data=nclt backbone=resnet50 backbone.pretrained=true trainer=gpu
# CPU cost on the synthetic default: ~15 min per RGB run on 2 cores (fusion runs longer): 6 rows x 3 seeds.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
SEEDS=${SEEDS:-0,1,2}
for exp in table1_panorama_rgb table1_bev_rgb_gem table1_bev_rgb_dft \
           table1_panorama_fusion table1_bev_fusion_gem table1_bev_fusion_dft; do
  "$PY" -m bevpr.train -m +experiment="$exp" seed="$SEEDS" "$@"
done
# a Markdown table of the test metrics of every run (bevpr.reporting.table)
"$PY" -m bevpr.reporting.table outputs/experiments/table1_* || true
