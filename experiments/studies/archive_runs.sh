#!/bin/bash
# Copy the small files of finished study runs (config, test tables and summaries, run record, train log) from a
# study root (default outputs/studies) into experiments/results/runs/studies, so that
#   python -m bevpr.study NAME --report-only --root experiments/results/runs/studies
# regenerates the committed report without the checkpoints. Trainings (ARM/seedN), their evaluations
# (ARM/seedN/eval/EVALUATION) and training-free runs (ARM, e.g. Scan Context) are all archived; a run counts once
# it holds its test files (written last).
set -euo pipefail
src=${1:-outputs/studies}
dst=${2:-experiments/results/runs/studies}
find "$src" -name test_summary.json -printf '%h\n' | sort | while read -r run; do
  [ -f "$run/test_queries.csv" ] || continue
  out="$dst/${run#"$src"/}"
  mkdir -p "$out"
  for f in config.yaml checkpoint_config.yaml test_metrics.json test_queries.csv test_summary.json study_run.json train.log evaluate.log data_wait.json run_label.txt; do
    if [ -f "$run/$f" ]; then cp "$run/$f" "$out/$f"; fi  # not `[ ] && cp`: under set -e a missing last file failed the script
  done
done
echo "archived to $dst: $(find "$dst" -name test_summary.json | wc -l) runs"
