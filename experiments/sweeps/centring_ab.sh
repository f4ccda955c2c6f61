#!/bin/bash
# The DFT head with and without spectrum centring (aggregator.centre=true | false) on the default run (make train's
# recipe), seeds $SEEDS (default "4 3 0 1 2": the seeds that collapsed first), both arms on this tree, alternating
# the order per seed (uncentred first on even seeds), precision $PRECISION (default auto; the resolved one is in
# each config.yaml). Archive: experiments/results/runs/centring_ab/{centred,uncentred}/seed<S>; comparison:
# experiments/results/centring_ab_quality.json (centred - uncentred). The run, archive and resume rules are
# default_run_ab.sh's. Commits nothing.
# Usage: experiments/sweeps/centring_ab.sh [extra train overrides]     (run from the repository root)
set -u
SEEDS=${SEEDS:-"4 3 0 1 2"}
PRECISION=${PRECISION:-auto}
source "$(dirname "$0")/default_run_ab.sh"
# its archive was trained before gradient clipping: more seeds keep that (pinned)
ab_sweep centring_ab "centred aggregator.centre=true" "uncentred aggregator.centre=false" precision=$PRECISION \
  trainer.gradient_clip_val=null "$@"
