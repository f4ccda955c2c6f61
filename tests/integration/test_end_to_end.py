"""The default model (deformable attention + DFT, with the yaw head) end to end on the tiny synthetic world:
generate, train a few steps, test, then ``python -m bevpr.localize`` on the run folder. The trained model must
beat its untrained self on the test queries, and the localization CLI must agree with the training's test
evaluation (same retrieval, same yaw sign)."""

from __future__ import annotations

import json
import subprocess
import sys

import lightning as L
import pytest

from bevpr.data.inputs import build_datamodule
from bevpr.train import run_training
from bevpr.training.module import PlaceRecognitionModule
from tests.fixtures.config import REPO, TINY_WORLD, compose_train
from tests.fixtures.training import evaluate_recall, random_ranking_recall, tb_scalars

# the default groups (encoder=deformable, aggregator=dft, backbone=tiny) at debug=fast sizes, smaller grids
SMALL = ["model.num_sectors=32", "model.num_rings=16", "encoder.grid_size=16", "callbacks.recall.grid_queries=0"]


def _cfg(world_root, out, *extra):
    return compose_train(
        "debug=fast",
        f"data.root={world_root}",
        *TINY_WORLD,
        *SMALL,
        f"paths.output_dir={out}",
        f"paths.root={out.parent}",
        *extra,
    )


@pytest.fixture(scope="module")
def default_run(tiny_synthetic_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("default") / "run"
    cfg = _cfg(tiny_synthetic_world, out)
    assert cfg.encoder._target_.endswith("DeformableBEVEncoder") and cfg.aggregator._target_.endswith("DFTHead")
    return out, cfg, run_training(cfg)


def test_default_model_beats_its_untrained_self(default_run):
    out, cfg, m = default_run
    L.seed_everything(int(cfg.seed))  # run_training seeds, then builds the module: the same initial weights
    untrained = PlaceRecognitionModule(cfg)
    dm = build_datamodule(cfg.datamodule, untrained.model.input_spec)
    dm.setup("test")
    split, radius = dm.test_set.split, float(cfg.data.revisit_radius)
    qxy, dbxy = split.xy[split.query_idx], split.xy[split.db_idx]
    n = int(m["test/queries_evaluated"])
    hits = round(m["test/R@1"] * n)
    before = evaluate_recall(untrained.model, dm.test_set, (1,), radius)
    assert before.evaluated == n
    assert hits > round(before[1] * n), (hits, before[1] * n, n)
    # 8 steps on the tiny world's 10 test queries cannot show significance against the chance level (0.18 here,
    # up to 0.27 per query); test_train_fast does that on the pillar world. Chance is still a floor:
    assert m["test/R@1"] >= random_ranking_recall(qxy, dbxy, 1, radius), m["test/R@1"]
    # the yaw head trained and its error is reported
    assert tb_scalars(out, "train/yaw_loss")[-1][1] > 0
    assert 0 <= m["test/yaw_err_all_p50"] <= 180


def test_localize_on_the_run_agrees_with_its_test_evaluation(default_run, tmp_path):
    out, _, m = default_run
    loc = tmp_path / "loc"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "bevpr.localize",
            f"checkpoint={out}",
            "map.session=db",
            "map.region=test",
            "query.session=query",
            "query.region=test",
            "pose=none",  # retrieval only: the same heading as the test evaluation (db yaw + phase correlation)
            f"hydra.run.dir={loc}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((loc / "localize_summary.json").read_text())
    assert s["checkpoint"].endswith("best.ckpt") and s["queries"] == m["test/queries_evaluated"]
    # the training's test evaluation (database db/test, queries query/test) is the same retrieval ...
    assert s["share_within_2m"] == pytest.approx(m["test/R@1"], abs=1e-6)
    # ... and the same yaw convention: heading error = |estimate - (yaw_q - yaw_db)|
    assert s["median_heading_error_deg"] == pytest.approx(m["test/yaw_err_all_p50"], abs=0.05)
    assert len((loc / "localize.csv").read_text().splitlines()) == 1 + s["queries"]
