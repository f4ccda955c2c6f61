#!/bin/bash
# bf16-mixed against 32-true on the default run (make train's recipe), seeds $SEEDS (default 0..4), both arms on this
# tree, alternating the order per seed. Each run: a GEMM speed probe before and after, /usr/bin/time, then its files
# archived under experiments/results/runs/precision_ab/<arm>/seed<S> with its training curves, and the paired
# comparison (python -m bevpr.compare) regenerated into experiments/results/precision_ab_quality.json.
# Resumable: an arm/seed whose archive holds a test_summary.json is skipped. Commits nothing.
# Usage: experiments/sweeps/precision_ab.sh [extra train overrides]     (run from the repository root)
set -u
SEEDS=${SEEDS:-"0 1 2 3 4"}
A=experiments/results/runs/precision_ab
for seed in $SEEDS; do
  if [ $((seed % 2)) -eq 0 ]; then order="32-true bf16-mixed"; else order="bf16-mixed 32-true"; fi
  for prec in $order; do
    arm=$([ "$prec" = 32-true ] && echo fp32 || echo bf16)
    [ -f $A/$arm/seed$seed/test_summary.json ] && continue
    d=$PWD/outputs/precision_ab/$arm/seed$seed
    rm -rf "$d"; mkdir -p "$d"
    echo "$(date -u +%T) start $arm seed $seed"
    python -m bevpr.speed_probe --out "$d/probe_before.json" > /dev/null
    /usr/bin/time -f "%e %U %S %M" -o "$d/time.txt" \
      python -m bevpr.train precision=$prec seed=$seed hydra.run.dir="$d" "$@" > "$d/console.log" 2>&1
    rc=$?
    python -m bevpr.speed_probe --out "$d/probe_after.json" > /dev/null
    echo "$(date -u +%T) end $arm seed $seed rc=$rc (wall, user, system s, peak RSS kB: $(cat "$d/time.txt"))"
    [ $rc -eq 0 ] || continue
    mkdir -p $A/$arm/seed$seed
    cp "$d"/{config.yaml,test_metrics.json,test_queries.csv,test_summary.json,train.log,data_wait.json,time.txt} \
       "$d"/{probe_before.json,probe_after.json} $A/$arm/seed$seed/
    python experiments/training_curves.py "$d" --out-dir $A/$arm > /dev/null
    if [ -d $A/fp32 ] && [ -d $A/bf16 ]; then
      python -m bevpr.compare $A/bf16 $A/fp32 --json experiments/results/precision_ab_quality.json
    fi
  done
done
