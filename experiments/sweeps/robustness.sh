#!/usr/bin/env bash
# Robustness to calibration and synchronization faults, vanilla vs deformable (the grids are in
# conf/experiment/robustness_{calibration,sync}.yaml), then the localization of each run's test queries:
# median position / heading error and share within 2 m per fault level.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
SEEDS=${SEEDS:-0,1,2}
"$PY" -m bevpr.train -m +experiment=robustness_calibration seed="$SEEDS" "$@"
"$PY" -m bevpr.train -m +experiment=robustness_sync seed="$SEEDS" "$@"
# localization (position / heading) with every run's best checkpoint, in that run's own (faulty) world
for ckpt in outputs/experiments/robustness_*/multirun/*/*/checkpoints/best.ckpt; do
  [ -f "$ckpt" ] || continue
  run=$(dirname "$(dirname "$ckpt")")
  "$PY" -m bevpr.localize checkpoint="'$ckpt'" map.session=db map.region=test query.session=query query.region=test \
    hydra.run.dir="'$run/localize'"   # quoted: run folder names hold '=' and ','
done
"$PY" -m bevpr.reporting.table outputs/experiments/robustness_* || true
