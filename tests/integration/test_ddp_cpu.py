"""``trainer=ddp_cpu``: the default model trained by 2 CPU processes (gloo). The recall that rank 0 logs from the
descriptors gathered over both ranks equals a single-process evaluation of the same checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from bevpr.training.module import PlaceRecognitionModule
from tests.fixtures.config import REPO, TINY_WORLD, compose_train
from tests.fixtures.training import evaluate_recall, tb_scalars

SMALL = ["model.num_sectors=32", "model.num_rings=16", "encoder.grid_size=16", "callbacks.recall.grid_queries=0"]


@pytest.fixture(scope="module")
def ddp_run(tiny_synthetic_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp") / "run"
    over = ["debug=fast", "trainer=ddp_cpu", f"data.root={tiny_synthetic_world}", *TINY_WORLD, *SMALL]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    env.pop("OMP_NUM_THREADS", None)
    r = subprocess.run(
        [sys.executable, "-m", "bevpr.train", *over, f"hydra.run.dir={out}", f"paths.root={out.parent}"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    return out, compose_train(*over, f"paths.output_dir={out}"), r


def test_two_processes_trained_with_gloo(ddp_run):
    out, _, r = ddp_run
    log = r.stdout + r.stderr
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in log, log[-3000:]
    ck = PlaceRecognitionModule.load_from_checkpoint(out / "checkpoints/last.ckpt", weights_only=False)
    assert ck.hparams.cfg["trainer"]["devices"] == 2 and ck.hparams.cfg["trainer"]["precision"] == "32-true"


def test_gathered_metrics_equal_a_single_process_evaluation(ddp_run):
    out, cfg, _ = ddp_run
    from hydra.utils import instantiate

    dm = instantiate(cfg.datamodule, input="images", load_scans=False)
    dm.setup(None)
    radius = float(cfg.data.revisit_radius)
    last = PlaceRecognitionModule.load_from_checkpoint(out / "checkpoints/last.ckpt", weights_only=False)
    val = evaluate_recall(last.model, dm.val_set, (1, 5), radius)
    assert val.evaluated == len(dm.val_set.split.query_idx)  # all queries gathered, none twice
    assert tb_scalars(out, "val/R@1")[-1][1] == pytest.approx(val[1], abs=1e-6)
    assert tb_scalars(out, "val/R@5")[-1][1] == pytest.approx(val[5], abs=1e-6)
    best = PlaceRecognitionModule.load_from_checkpoint(out / "checkpoints/best.ckpt", weights_only=False)
    test = evaluate_recall(best.model, dm.test_set, (1, 5), radius)
    logged = json.loads((out / "test_metrics.json").read_text())
    assert logged["test/queries_evaluated"] == test.evaluated
    assert (logged["test/R@1"], logged["test/R@5"]) == pytest.approx((test[1], test[5]), abs=1e-6)
