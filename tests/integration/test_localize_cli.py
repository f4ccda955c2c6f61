"""``python -m bevpr.localize`` end to end: a debug=fast training run on the tiny synthetic world, then the CLI
on its run folder. Localization and the training's test evaluation must agree (same retrieval, same yaw sign)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir

import bevpr  # noqa: F401
from tests.fixtures.config import CONF, REPO

TINY_WORLD = [
    "data.world.size=tiny",
    "data.image_size=[16,32]",
    "data.world.lidar.beams=8",
    "data.world.lidar.azimuth_resolution_deg=6.0",
]


def localize_cli(*overrides, cwd=REPO):
    return subprocess.run(
        [sys.executable, "-m", "bevpr.localize", *overrides], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def test_cli_refuses_a_missing_checkpoint_by_name(tmp_path):
    r = localize_cli(
        f"checkpoint={tmp_path / 'gone.ckpt'}",
        "map.session=db",
        "query.session=query",
        f"hydra.run.dir={tmp_path / 'out'}",
    )
    assert r.returncode != 0
    assert "gone.ckpt: no such file; expected a bevpr training checkpoint" in r.stderr


@pytest.mark.slow
def test_fast_run_then_localize_agrees_with_the_test_evaluation(tmp_path):
    from bevpr.train import run_training

    out = tmp_path / "run"
    over = [
        "debug=fast",
        f"data.root={tmp_path / 'data'}",
        *TINY_WORLD,
        "logger=none",
        f"paths.output_dir={out}",
        f"paths.root={tmp_path}",
        "model.num_sectors=32",
        "model.num_rings=16",
    ]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        metrics = run_training(compose("train", overrides=over))
    loc_dir = tmp_path / "loc"
    r = localize_cli(
        f"checkpoint={out}",
        "map.session=db",
        "map.region=test",
        "query.session=query",
        "query.region=test",
        f"hydra.run.dir={loc_dir}",
        f"map.path={tmp_path / 'map'}",
        "pose=none",  # the retrieval-only answer is the evaluation's; pose=bev re-ranks and moves it
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "median position error" in r.stdout
    s = json.loads((loc_dir / "localize_summary.json").read_text())
    assert s["checkpoint"].endswith("best.ckpt") and s["queries"] == metrics["test/queries_evaluated"]
    # the training's test evaluation (database db/test, queries query/test) is the same retrieval ...
    assert s["share_within_2m"] == pytest.approx(metrics["test/R@1"], abs=1e-4)
    # ... and the same yaw convention: heading error = |estimate - (yaw_q - yaw_db)|
    assert s["median_heading_error_deg"] == pytest.approx(metrics["test/yaw_err_all_p50"], abs=0.05)
    rows = (loc_dir / "localize.csv").read_text().splitlines()
    assert len(rows) == 1 + s["queries"]
    # with metric pose (the default) on the same map: re-ranking by the BEV peak and metric positions
    pose_dir = tmp_path / "loc_pose"
    r = localize_cli(
        f"checkpoint={out}", "map.session=db", "map.region=test", "query.session=query", "query.region=test",
        f"hydra.run.dir={pose_dir}", f"map.path={tmp_path / 'map_pose'}",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    sp = json.loads((pose_dir / "localize_summary.json").read_text())
    assert sp["queries"] == s["queries"] and sp["pose"] is not None and sp["median_timings_ms"]["pose"] > 0
