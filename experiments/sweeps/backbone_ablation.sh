#!/usr/bin/env bash
# Backbone ablation (paper Sec. V-F): 4 backbones x {RGB, fusion} (the grid is in conf/experiment/backbone_ablation.yaml)
# x seeds. Pretrained ImageNet weights must be in the local torch cache (or pass backbone.weights_path=...).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
"$PY" -m bevpr.train -m +experiment=backbone_ablation seed="${SEEDS:-0,1,2}" backbone.pretrained="${PRETRAINED:-true}" "$@"
"$PY" -m bevpr.reporting.table outputs/experiments/backbone_ablation || true
