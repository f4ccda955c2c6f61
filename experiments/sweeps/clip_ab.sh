#!/bin/bash
# Gradient clipping on the default run (make train's recipe, spectrum centring on): total-norm clipping at 1.0
# (trainer.gradient_clip_val=1.0) against none, seeds $SEEDS (default "2 0 1 3 4 5": seed 2 first, the centred
# run whose yaw loss never fell, docs/design.md "Gradient clipping"), precision $PRECISION (default auto; the
# resolved one is in each config.yaml). Archive: experiments/results/runs/clip_ab/{clip1,noclip}/seed<S>;
# comparison: experiments/results/clip_ab_quality.json (clip1 - noclip). The run, archive and resume rules are
# default_run_ab.sh's: an arm/seed already archived is not rerun. Commits nothing.
# Usage: experiments/sweeps/clip_ab.sh [extra train overrides]     (run from the repository root)
# Another model: NAME=clip_ab_vanilla SEEDS=0 experiments/sweeps/clip_ab.sh encoder=vanilla (archive and json under NAME).
# The archives of other models: clip_ab_vanilla (encoder=vanilla, seeds 0-2), clip_ab_fusion (fusion=lidar, 0-2),
# clip_ab_panorama (encoder=panorama, 0-5), clip_ab_bev_gem (aggregator=gem, 0-2).
set -u
SEEDS=${SEEDS:-"2 0 1 3 4 5"}
PRECISION=${PRECISION:-auto}
NAME=${NAME:-clip_ab}
source "$(dirname "$0")/default_run_ab.sh"
ab_sweep "$NAME" "clip1 trainer.gradient_clip_val=1.0" "noclip trainer.gradient_clip_val=null" precision=$PRECISION "$@"
