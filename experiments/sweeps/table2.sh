#!/usr/bin/env bash
# Paper Table II rows of our method (vanilla vs deformable, RGB and vision-LiDAR fusion) and Table IV (yaw
# quartiles test/yaw_err_p25|p50|p75 of the deformable rows), 3 seeds.  Usage: experiments/sweeps/table2.sh [overrides]
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
SEEDS=${SEEDS:-0,1,2}
for exp in table2_vanilla_rgb table2_deformable_rgb table2_vanilla_fusion table2_deformable_fusion; do
  "$PY" -m bevpr.train -m +experiment="$exp" seed="$SEEDS" "$@"
done
"$PY" -m bevpr.reporting.table outputs/experiments/table2_* || true
