"""experiments/backbone_budget.py: a resumed study refuses runs whose recipe differs from the runs it holds."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from tests.fixtures.scripts import load_experiment


def _module():
    return load_experiment("backbone_budget")


def _finished_study(tmp_path: Path, overrides: tuple[str, ...]) -> Path:
    """A results file with one finished tiny run (seed 0) whose archived config.yaml was composed with overrides;
    its run folder is gone, as on a fresh clone."""
    from bevpr.study.recipe import compose_train_config

    cfg = compose_train_config(("backbone=tiny", "seed=0", "trainer.max_time=00:00:04:00", "trainer.max_epochs=1000",
                                "test_after_fit=false", *overrides))  # fmt: skip
    archive = tmp_path / "archive" / "tiny-seed0"
    archive.mkdir(parents=True)
    (archive / "config.yaml").write_text(yaml.safe_dump(cfg))
    results = tmp_path / "budget.jsonl"
    row = {"backbone": "tiny", "seed": 0, "run_dir": str(tmp_path / "gone" / "tiny-seed0"), "val_R@1_k": 1}
    results.write_text(json.dumps(row) + "\n")
    return results


def _no_training(*a, **k):
    raise AssertionError(f"a training was started: {a}")


def test_a_changed_default_stops_the_resume_before_any_training(tmp_path, monkeypatch, capsys):
    mod = _module()
    results = _finished_study(tmp_path, ("trainer.gradient_clip_val=null",))  # the earlier runs were unclipped
    monkeypatch.setattr(mod.subprocess, "run", _no_training)
    argv = ["--seeds", "1", "--backbones", "tiny", "resnet18", "--max-time", "00:00:04:00", "--results", str(results),
            "--archive", str(tmp_path / "archive"), "--root", str(tmp_path / "runs")]  # fmt: skip
    assert mod.main(argv) == 2
    err = capsys.readouterr().err
    assert "trainer.gradient_clip_val: 1.0 (now) vs None" in err and str(results) in err
    assert "tiny-seed0/config.yaml" in err and "nothing was trained" in err
    assert results.read_text().count("\n") == 1  # the results file is untouched


def test_restating_the_earlier_value_or_a_new_budget_is_what_the_check_sees(tmp_path):
    mod = _module()
    results = _finished_study(tmp_path, ("trainer.gradient_clip_val=null",))
    rows = mod.done_runs(results)

    class Args:
        max_time = "00:00:04:00"
        override = ["trainer.gradient_clip_val=null"]
        archive = tmp_path / "archive"

    assert mod.recipe_drift(rows, "tiny", 1, Args) == []  # pinned: seed 1 may join
    assert mod.recipe_drift(rows, "resnet18", 0, Args) == []  # no resnet18 run yet: held to tiny's but the backbone
    Args.override = []
    (line,) = mod.recipe_drift(rows, "resnet18", 0, Args)  # its pair partner was unclipped: so must it be
    assert line.endswith("trainer.gradient_clip_val: 1.0 (now) vs None") and "tiny-seed0/config.yaml" in line
    Args.override = ["trainer.gradient_clip_val=null"]
    Args.max_time = "00:00:05:00"
    (line,) = mod.recipe_drift(rows, "tiny", 1, Args)
    assert line.endswith("trainer.max_time: '00:00:05:00' (now) vs '00:00:04:00'")


def test_archive_run_copies_the_config_and_log_and_skips_what_is_missing(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 3\n")
    (run / "train.log").write_text("log\n")
    mod = _module()
    mod.archive_run(run, tmp_path / "archive" / "tiny-seed3")
    assert (tmp_path / "archive" / "tiny-seed3" / "config.yaml").read_text() == "seed: 3\n"
    assert sorted(p.name for p in (tmp_path / "archive" / "tiny-seed3").iterdir()) == ["config.yaml", "train.log"]
    (run / "train.log").unlink()
    mod.archive_run(run, tmp_path / "archive" / "tiny-seed4")  # no log: the config alone, no temporary left
    assert [p.name for p in (tmp_path / "archive" / "tiny-seed4").iterdir()] == ["config.yaml"]
