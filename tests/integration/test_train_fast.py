"""End to end: debug=fast training on a small true-format dataset, TensorBoard read-back, exact resume,
same seed same recall, non-finite loss, Hydra errors, multirun (training engineer)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from train_helpers import write_place_dataset

import bevpr  # noqa: F401
from bevpr.train import run_training
from bevpr.training.module import NonFiniteLossError

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return write_place_dataset(tmp_path_factory.mktemp("fastdata"), length=120.0, step=1.5)


def _cfg(data_root, out, *extra):
    enc = [] if any(e.startswith("encoder=") for e in extra) else ["encoder=panorama"]  # fast baseline
    over = [
        "debug=fast",
        *enc,
        "data.name=tiny_test",
        f"data.root={data_root}",
        "datamodule.panorama_size=[16,64]",
        f"paths.output_dir={out}",
        f"paths.root={out.parent}",
        "callbacks.recall.grid_queries=2",
        *extra,
    ]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("train", overrides=over)


def _scalars(run_dir, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    vals = []
    for ev in sorted((run_dir / "tensorboard").glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(ev), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags().get("scalars", []):
            vals += [(e.step, e.value) for e in acc.Scalars(tag)]
    return vals


def _weights(ckpt):
    return torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]


@pytest.fixture(scope="module")
def fast_run(data_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("fast") / "run"
    return out, run_training(_cfg(data_root, out))


def test_fast_run_writes_everything_and_tensorboard_has_recall(fast_run):
    out, m = fast_run
    for f in ("config.yaml", "checkpoints/best.ckpt", "checkpoints/last.ckpt", "test_queries.csv", "data_wait.json"):
        assert (out / f).is_file(), f
    r1 = _scalars(out, "val/R@1")
    assert len(r1) == 2 and all(0.0 <= v <= 1.0 for _, v in r1)
    assert abs(r1[-1][1] - m["val/R@1"]) < 1e-6
    assert _scalars(out, "train/active_triplets") and _scalars(out, "val/R@1_at_5m")
    ck = torch.load(out / "checkpoints/best.ckpt", map_location="cpu", weights_only=False)
    assert ck["hyper_parameters"]["cfg"]["backbone"]["name"] == "tiny"  # resolved config inside
    header = (out / "test_queries.csv").read_text().splitlines()[0]
    assert header.startswith("query_id,session,frame_id,x,y,yaw,top_k_db_ids,top_k_dist_m,top_k_desc_dist")
    assert "test/R@1" in m and 0 <= m["test/R@1"] <= 1
    from bevpr.reporting.table import collect, markdown

    rows = collect([out])
    assert len(rows) == 1 and rows[0]["backbone"] == "tiny" and "test/R@1" in markdown(rows)
    # the tiny model learns something: better than chance (1 positive among ~16 database places)
    assert m["val/R@5"] > 0.3


def test_resume_matches_uninterrupted_and_same_seed_same_recall(fast_run, data_root, tmp_path):
    a, ma = fast_run  # uninterrupted, 2 epochs
    b = tmp_path / "b"
    run_training(_cfg(data_root, b, "test_after_fit=false", "+callbacks.stop._target_=train_helpers.StopAfterEpoch"))
    assert torch.load(b / "checkpoints/last.ckpt", weights_only=False)["epoch"] == 0
    # an independent run with the same seed: same recall after epoch 0
    assert _scalars(b, "val/R@1")[0] == _scalars(a, "val/R@1")[0]
    mb = run_training(_cfg(data_root, b, "test_after_fit=false", "ckpt_path=last"))
    wa, wb = _weights(a / "checkpoints/last.ckpt"), _weights(b / "checkpoints/last.ckpt")
    assert wa.keys() == wb.keys()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0, msg=k)
    ca, cb = (torch.load(p / "checkpoints/last.ckpt", weights_only=False) for p in (a, b))
    assert ca["global_step"] == cb["global_step"] and ca["epoch"] == cb["epoch"]
    assert ca["lr_schedulers"] == cb["lr_schedulers"]
    assert ma["val/R@1"] == mb["val/R@1"] and ma["val/R@5"] == mb["val/R@5"]


def test_non_finite_loss_stops_with_step_and_batch(data_root, tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"global step 0, epoch 0, batch 0"):
        run_training(_cfg(data_root, tmp_path / "nan", "loss.margin=nan"))


def _cli(*args, timeout=120):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "-m", "bevpr.train", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_cli_typo_names_the_options():
    r = _cli("encoder=panoramma")
    assert r.returncode != 0
    assert "Available options" in r.stderr and "deformable" in r.stderr


@pytest.mark.slow
def test_multirun_one_folder_per_run(data_root, tmp_path):
    r = _cli(
        "-m",
        "debug=fast",
        "encoder=panorama",
        "data.name=tiny_test",
        f"data.root={data_root}",
        "datamodule.panorama_size=[16,64]",
        f"paths.root={tmp_path}",
        "trainer.max_epochs=1",
        "test_after_fit=false",
        "seed=1,2",
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    runs = sorted((tmp_path / "multirun").glob("*/*"))
    runs = [p for p in runs if p.is_dir()]
    assert len(runs) == 2 and all((p / "checkpoints" / "last.ckpt").is_file() for p in runs), runs


def test_bev_model_trains_with_yaw_loss_and_reports_yaw_error(data_root, tmp_path):
    out = tmp_path / "bev"
    m = run_training(
        _cfg(
            data_root,
            out,
            "encoder=vanilla",
            "model.bev_channels=16",
            "trainer.max_epochs=1",
            "test_after_fit=false",
            "trainer.limit_train_batches=4",
        )
    )
    assert "val/yaw_err_p50" in m or "val/yaw_err_all_p50" in m
    assert _scalars(out, "train/yaw_loss")[-1][1] > 0
