"""experiments/training_curves.py: per-epoch means of the per-step training scalars, read from TensorBoard files."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("training_curves", ROOT / "experiments" / "training_curves.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_epoch_means_split_the_steps_at_the_epoch_ends(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "seed3"
    writer = SummaryWriter(str(run / "tensorboard"))
    # two epochs of 4 steps (steps 0-3, 4-7); loss_epoch logged at each epoch's last step, as Lightning does
    for step in range(8):
        writer.add_scalar("train/pos_dist", float(step), step)
        writer.add_scalar("train/triplet_loss", 0.2 if step < 4 else 0.1, step)
    writer.add_scalar("train/loss_epoch", 0.2, 3)
    writer.add_scalar("train/loss_epoch", 0.1, 7)
    writer.close()
    assert _module().main([str(run), "--out-dir", str(tmp_path / "out")]) == 0
    curves = json.loads((tmp_path / "out" / "seed3" / "curves.json").read_text())
    assert curves["epoch_means"]["train/pos_dist"] == pytest.approx([1.5, 5.5])  # means of 0..3 and 4..7
    assert curves["epoch_means"]["train/triplet_loss"] == pytest.approx([0.2, 0.1])
    assert [s for s, _ in curves["scalars"]["train/loss_epoch"]] == [3, 7]
    assert "train/neg_dist" not in curves["epoch_means"]  # not logged: left out, not zero


def test_a_folder_without_event_files_is_named_in_the_error(tmp_path):
    (tmp_path / "run" / "tensorboard").mkdir(parents=True)
    with pytest.raises(SystemExit, match="run/tensorboard: no TensorBoard event files"):
        _module().main([str(tmp_path / "run")])
