# bevpr developer commands. `make test` works on a fresh clone with nothing installed.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
STEP_ARGS ?=

.PHONY: install test test-wheel test-all train bench lint format tensorboard clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow" $(ARGS)

# the built wheel, installed (not editable) into a fresh venv, runs `bevpr-train debug=fast` outside the checkout
test-wheel: $(STAMP)
	.ci/test-wheel $(BIN)/python

test-all: $(STAMP)
	$(BIN)/python -m pytest -q $(ARGS)

train: $(STAMP)
	$(BIN)/python -m bevpr.train $(ARGS)

bench: $(STAMP)   # per-stage fp32 vs bf16 (synthetic, NCLT), map-building places/s, training step per encoder, polar + yaw vs the former code
	$(BIN)/python experiments/bench_bev.py --out experiments/results/bench_bev_precision.json $(ARGS)
	$(BIN)/python experiments/bench_train_step.py --models deformable vanilla deformable+lidar vanilla+lidar \
		--out experiments/results/train_step.json $(STEP_ARGS)
	$(BIN)/python experiments/bench_polar_yaw.py --out experiments/results/bench_polar_yaw.json

lint: $(STAMP)
	$(BIN)/ruff check src tests experiments
	$(BIN)/ruff format --check src tests experiments

format: $(STAMP)
	$(BIN)/ruff format src tests experiments
	$(BIN)/ruff check --fix src tests experiments

tensorboard: $(STAMP)
	$(BIN)/tensorboard --logdir outputs

clean:
	rm -rf $(VENV) build dist *.egg-info src/*.egg-info .pytest_cache .ruff_cache
