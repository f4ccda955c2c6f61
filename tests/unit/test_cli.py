"""Console entry points (bevpr.cli.run_cli): a user error prints one message naming the file or key and exits
with status 2; BEVPR_DEBUG=1 keeps the traceback; bugs keep theirs; configs resolve from the checkout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import bevpr.cli
from bevpr import evaluate, localize, prepare, train
from bevpr.cli import EXIT_USER_ERROR, user_error_message
from bevpr.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _keep_grad_mode():
    """The evaluate / localize entry points switch autograd off for their process; give it back to later tests."""
    enabled = torch.is_grad_enabled()
    yield
    torch.set_grad_enabled(enabled)


@pytest.fixture
def corrupt_ckpt(tmp_path):
    p = tmp_path / "broken.ckpt"
    p.write_bytes(b"\x80\x04 this is not a pickle")
    return p


@pytest.fixture
def foreign_ckpt(tmp_path):
    p = tmp_path / "foreign.ckpt"
    torch.save({"model": {"w": torch.zeros(2)}, "epoch": 3}, p)  # a torch file, not a bevpr checkpoint
    return p


def run_entry(monkeypatch, capsys, module, *args):
    """Run ``module.main()`` as its console script would, in-process; returns (exit code, stderr)."""
    monkeypatch.setattr(sys, "argv", [module.__name__, *args])
    monkeypatch.delenv("BEVPR_DEBUG", raising=False)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as info:
        module.main()
    err = capsys.readouterr().err
    return info.value.code, err


def assert_one_clear_message(err: str, *needles: str, max_lines: int | None = 6) -> None:
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[0].startswith("bevpr-") and ": error: " in lines[0], err
    assert max_lines is None or len(lines) <= max_lines, err  # the message and the debug hint
    for needle in needles:
        assert needle in err, (needle, err)


def test_configs_come_from_the_checkout_when_running_from_one():
    assert bevpr.cli.CONFIG_PATH == str(REPO / "conf")


@pytest.mark.parametrize("which", ["corrupt", "foreign"])
def test_evaluate_names_a_bad_checkpoint(monkeypatch, capsys, tmp_path, request, which):
    ckpt = request.getfixturevalue(f"{which}_ckpt")
    code, err = run_entry(monkeypatch, capsys, evaluate, f"ckpt_path={ckpt}", f"hydra.run.dir={tmp_path / 'run'}")
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, str(ckpt), "expected a bevpr training checkpoint")


def test_localize_names_a_corrupt_checkpoint(monkeypatch, capsys, tmp_path, corrupt_ckpt):
    args = [f"checkpoint={corrupt_ckpt}", "map.session=db", "query.session=query", f"hydra.run.dir={tmp_path}"]
    code, err = run_entry(monkeypatch, capsys, localize, *args)
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, str(corrupt_ckpt), "cannot be read as a torch checkpoint")


def test_train_refuses_to_resume_from_a_foreign_file(monkeypatch, capsys, tmp_path, foreign_ckpt):
    args = ["debug=fast", f"ckpt_path={foreign_ckpt}", f"hydra.run.dir={tmp_path / 'run'}"]  # checked before any work
    code, err = run_entry(monkeypatch, capsys, train, *args)
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, str(foreign_ckpt), "is not a bevpr checkpoint")


def test_config_mistakes_name_the_key(monkeypatch, capsys, tmp_path):
    code, err = run_entry(monkeypatch, capsys, train, "datamodule.batch_sise=4", f"hydra.run.dir={tmp_path}")
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, "datamodule.batch_sise")
    code, err = run_entry(monkeypatch, capsys, train, "encoder=transformer", f"hydra.run.dir={tmp_path}")
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, "encoder/transformer", "deformable", max_lines=None)  # lists the options
    code, err = run_entry(monkeypatch, capsys, evaluate, f"hydra.run.dir={tmp_path}")  # ckpt_path: ???
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, "ckpt_path")
    code, err = run_entry(monkeypatch, capsys, evaluate, "ckpt_path=x.ckpt", "split=train", f"hydra.run.dir={tmp_path}")
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, "split must be 'test' or 'val', got 'train'")


def test_bad_paths_and_bad_data_name_the_file(monkeypatch, capsys, tmp_path):
    missing = tmp_path / "nowhere"
    code, err = run_entry(
        monkeypatch, capsys, prepare, "data=nclt", f"data.raw_root={missing}", f"hydra.run.dir={tmp_path}"
    )
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, str(missing), "data.raw_root")


def test_training_on_an_unprepared_dataset_names_the_folder(monkeypatch, capsys, tmp_path):
    empty = tmp_path / "nclt"
    empty.mkdir()
    args = ["data=nclt", f"data.root={empty}", "debug=fast", "logger=none", f"hydra.run.dir={tmp_path / 'run'}"]
    code, err = run_entry(monkeypatch, capsys, train, *args)
    assert code == EXIT_USER_ERROR
    assert_one_clear_message(err, str(empty), "dataset.json missing", "bevpr.prepare data=nclt")


def test_debug_switch_keeps_the_traceback(monkeypatch, tmp_path, corrupt_ckpt):
    monkeypatch.setattr(sys, "argv", ["bevpr.evaluate", f"ckpt_path={corrupt_ckpt}", f"hydra.run.dir={tmp_path}"])
    monkeypatch.setenv("BEVPR_DEBUG", "1")
    from bevpr.inference.errors import CheckpointError

    with pytest.raises(CheckpointError, match="broken.ckpt"):
        evaluate.main()
    assert "HYDRA_FULL_ERROR" not in os.environ  # restored after the run


def test_bugs_are_not_dressed_as_user_errors(monkeypatch, tmp_path):
    def buggy(cfg):
        raise IndexError("index 3 is out of bounds")

    monkeypatch.setattr(train, "run_training", buggy)
    monkeypatch.setattr(sys, "argv", ["bevpr.train", "debug=fast", f"hydra.run.dir={tmp_path}"])
    monkeypatch.delenv("BEVPR_DEBUG", raising=False)
    with pytest.raises(IndexError):
        train.main()


def test_user_error_classification():
    from hydra.errors import InstantiationException

    assert user_error_message(ConfigError("model.num_rings must be positive")) == "model.num_rings must be positive"
    assert "x.npy" in user_error_message(FileNotFoundError(2, "No such file or directory", "x.npy"))
    assert user_error_message(RuntimeError("CUDA error")) is None
    wrapped = InstantiationException("Error in call to target 'X'")
    wrapped.__cause__ = ConfigError("encoder.grid_size must be >= 1")
    assert user_error_message(wrapped) == "encoder.grid_size must be >= 1"
    bug = InstantiationException("Error in call to target 'X'")
    bug.__cause__ = ZeroDivisionError("division by zero")
    assert user_error_message(bug) is None
    worker = ValueError(
        "Caught PlaceDatasetError in DataLoader worker process 0.\nOriginal Traceback (most recent call last):\n"
        '  File "x.py", line 1\nbevpr.data.format.PlaceDatasetError: db/frames.csv: row 3: bad yaw'
    )
    from bevpr.data.format import PlaceDatasetError

    assert user_error_message(PlaceDatasetError(str(worker))) == "db/frames.csv: row 3: bad yaw"


def test_console_script_prints_no_traceback(tmp_path, corrupt_ckpt):
    env = {k: v for k, v in os.environ.items() if k not in ("BEVPR_DEBUG", "HYDRA_FULL_ERROR")}
    env["PYTHONPATH"] = str(REPO / "src")
    args = [f"checkpoint={corrupt_ckpt}", "map.session=db", "query.session=query", f"hydra.run.dir={tmp_path}"]
    res = subprocess.run(
        [sys.executable, "-m", "bevpr.localize", *args], capture_output=True, text=True, env=env, timeout=120
    )
    assert res.returncode == EXIT_USER_ERROR, res.stderr
    assert_one_clear_message(res.stderr, str(corrupt_ckpt))


def test_faiss_kernel_probing_stays_out_of_the_log():
    code = (
        "import logging, sys; logging.basicConfig(level=logging.INFO, stream=sys.stderr); import bevpr; import faiss; "
        "logging.getLogger('faiss.loader').warning('real faiss warnings still show')"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "Could not load library" not in res.stderr and "ModuleNotFoundError" not in res.stderr, res.stderr
    assert "real faiss warnings still show" in res.stderr
