#!/bin/bash
# bf16-mixed against 32-true on the default run (make train's recipe), seeds $SEEDS (default 0..4), both arms on this
# tree, alternating the order per seed (32-true first on even seeds). Archive: experiments/results/runs/precision_ab/
# {bf16,fp32}/seed<S>; comparison: experiments/results/precision_ab_quality.json (bf16 - fp32). The run, archive and
# resume rules are default_run_ab.sh's. Commits nothing.
# Usage: experiments/sweeps/precision_ab.sh [extra train overrides]     (run from the repository root)
# The archive precision_ab was trained before spectrum centring and gradient clipping, so more seeds of it keep
# that recipe (pinned below). NAME=<other> archives there with today's default recipe instead.
set -u
SEEDS=${SEEDS:-"0 1 2 3 4"}
NAME=${NAME:-precision_ab}
PINS=()
[ "$NAME" = precision_ab ] && PINS=(model.spectrum_centring=false trainer.gradient_clip_val=null)
source "$(dirname "$0")/default_run_ab.sh"
ab_sweep "$NAME" "bf16 precision=bf16-mixed" "fp32 precision=32-true" "${PINS[@]}" "$@"
