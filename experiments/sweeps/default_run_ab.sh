#!/bin/bash
# Shared by the A/B sweeps of the default run (precision_ab.sh, centring_ab.sh, clip_ab.sh): source it, then call
#   ab_sweep NAME "ARM_A OVERRIDES_A..." "ARM_B OVERRIDES_B..." [extra train overrides]
# For each seed of $SEEDS both arms run `python -m bevpr.train OVERRIDES seed=S [extra]` on this tree, B first on
# even seeds and A first on odd ones. Each run: a GEMM speed probe before and after, /usr/bin/time, then its files
# archived under experiments/results/runs/NAME/<arm>/seed<S> with its row label (the arm's overrides) and training
# curves, and the paired comparison (python -m bevpr.compare A B, i.e. A - B) regenerated into
# experiments/results/NAME_quality.json.
# Resumable: an arm/seed whose archive holds a test_summary.json is skipped. Commits nothing.

ab_run() {  # NAME SEED "ARM OVERRIDES..." [extra overrides]; status 0 only when it trained and archived a run
  local name=$1 seed=$2 spec=($3)
  shift 3
  local arm=${spec[0]} ov=("${spec[@]:1}")
  local A=experiments/results/runs/$name d=$PWD/outputs/$name/${spec[0]}/seed$seed
  [ -f $A/$arm/seed$seed/test_summary.json ] && return 1
  rm -rf "$d"; mkdir -p "$d"
  echo "$(date -u +%T) start $arm seed $seed"
  python -m bevpr.speed_probe --out "$d/probe_before.json" > /dev/null
  /usr/bin/time -f "%e %U %S %M" -o "$d/time.txt" \
    python -m bevpr.train "${ov[@]}" seed=$seed hydra.run.dir="$d" "$@" > "$d/console.log" 2>&1
  local rc=$?
  python -m bevpr.speed_probe --out "$d/probe_after.json" > /dev/null
  echo "$(date -u +%T) end $arm seed $seed rc=$rc (wall, user, system s, peak RSS kB: $(cat "$d/time.txt"))"
  [ $rc -eq 0 ] || return 1
  mkdir -p $A/$arm/seed$seed
  cp "$d"/{config.yaml,test_metrics.json,test_queries.csv,test_summary.json,train.log,data_wait.json,time.txt} \
     "$d"/{probe_before.json,probe_after.json} $A/$arm/seed$seed/
  echo "${ov[*]}" > $A/$arm/seed$seed/run_label.txt   # the row label of bevpr.reporting.table
  python experiments/training_curves.py "$d" --out-dir $A/$arm > /dev/null
}

ab_sweep() {  # NAME "ARM_A OVERRIDES_A..." "ARM_B OVERRIDES_B..." [extra overrides]
  local name=$1 a=$2 b=$3
  shift 3
  local A=experiments/results/runs/$name seed spec
  for seed in $SEEDS; do
    local order=("$b" "$a")
    [ $((seed % 2)) -eq 0 ] || order=("$a" "$b")
    for spec in "${order[@]}"; do
      ab_run "$name" "$seed" "$spec" "$@" || continue
      if [ -d "$A/${a%% *}" ] && [ -d "$A/${b%% *}" ]; then
        python -m bevpr.compare "$A/${a%% *}" "$A/${b%% *}" --json "experiments/results/${name}_quality.json"
      fi
    done
  done
}
