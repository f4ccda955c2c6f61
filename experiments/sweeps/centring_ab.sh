#!/bin/bash
# The DFT head with and without spectrum centring (aggregator.centre=true | false) on the default run (make train's
# recipe), seeds $SEEDS (default "4 3 0 1 2": the seeds that collapsed first), both arms on this tree, alternating
# the order per seed, precision $PRECISION (default auto; the resolved one is in each config.yaml). Each run: a GEMM
# speed probe before and after, /usr/bin/time, then its files archived under
# experiments/results/runs/centring_ab/<arm>/seed<S> with its training curves, and the paired comparison
# (python -m bevpr.compare) regenerated into experiments/results/centring_ab_quality.json.
# Resumable: an arm/seed whose archive holds a test_summary.json is skipped. Commits nothing.
# Usage: experiments/sweeps/centring_ab.sh [extra train overrides]     (run from the repository root)
set -u
SEEDS=${SEEDS:-"4 3 0 1 2"}
PRECISION=${PRECISION:-auto}
A=experiments/results/runs/centring_ab
for seed in $SEEDS; do
  if [ $((seed % 2)) -eq 0 ]; then order="false true"; else order="true false"; fi
  for centre in $order; do
    arm=$([ "$centre" = true ] && echo centred || echo uncentred)
    [ -f $A/$arm/seed$seed/test_summary.json ] && continue
    d=$PWD/outputs/centring_ab/$arm/seed$seed
    rm -rf "$d"; mkdir -p "$d"
    echo "$(date -u +%T) start $arm seed $seed"
    python -m bevpr.speed_probe --out "$d/probe_before.json" > /dev/null
    /usr/bin/time -f "%e %U %S %M" -o "$d/time.txt" \
      python -m bevpr.train aggregator.centre=$centre precision=$PRECISION seed=$seed hydra.run.dir="$d" "$@" \
      > "$d/console.log" 2>&1
    rc=$?
    python -m bevpr.speed_probe --out "$d/probe_after.json" > /dev/null
    echo "$(date -u +%T) end $arm seed $seed rc=$rc (wall, user, system s, peak RSS kB: $(cat "$d/time.txt"))"
    [ $rc -eq 0 ] || continue
    mkdir -p $A/$arm/seed$seed
    cp "$d"/{config.yaml,test_metrics.json,test_queries.csv,test_summary.json,train.log,data_wait.json,time.txt} \
       "$d"/{probe_before.json,probe_after.json} $A/$arm/seed$seed/
    echo "aggregator.centre=$centre" > $A/$arm/seed$seed/run_label.txt   # the row label of bevpr.reporting.table
    python experiments/training_curves.py "$d" --out-dir $A/$arm > /dev/null
    if [ -d $A/centred ] && [ -d $A/uncentred ]; then
      python -m bevpr.compare $A/centred $A/uncentred --json experiments/results/centring_ab_quality.json
    fi
  done
done
