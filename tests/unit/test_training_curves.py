"""experiments/training_curves.py: per-epoch means of the per-step training scalars, read from TensorBoard files."""

from __future__ import annotations

import json

import pytest

from tests.fixtures.scripts import load_experiment


def _module():
    return load_experiment("training_curves")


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


def test_run_summaries_reads_overrides_val_counts_and_the_gradient_norm_range(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    mod = load_experiment("run_summaries")  # imports its sibling training_curves.py, as when run as a script
    run = tmp_path / "s2"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "overrides.yaml").write_text("- seed=2\n- hydra.run.dir=/x\n- trainer.gradient_clip_val=1.0\n")
    (run / "train.log").write_text(
        "[..][bevpr.evaluation.callbacks][INFO] - val recall (1.6s): query: R@1 71/219\n"
        "[..][bevpr.evaluation.callbacks][INFO] - test recall (0.1s): query: R@1 244/686\n"
        "[..][bevpr.evaluation.callbacks][INFO] - val recall (3.9s): query: R@1 122/219\n"
    )
    writer = SummaryWriter(str(run / "tensorboard"))
    for step, g in enumerate([27.0, 3.5, 9.0]):
        writer.add_scalar("train/grad_norm", g, step)
    writer.add_scalar("train/loss_epoch", 0.5, 2)
    writer.close()
    assert mod.main([str(run), "--out", str(tmp_path / "out.json")]) == 0
    doc = json.loads((tmp_path / "out.json").read_text())
    (r,) = doc["runs"]
    assert r["overrides"] == ["seed=2", "trainer.gradient_clip_val=1.0"]  # hydra.* left out
    assert r["val_R@1"] == [[71, 219], [122, 219]]  # val lines only, in order
    assert r["grad_norm"]["min"] == 3.5 and r["grad_norm"]["max"] == 27.0 and r["grad_norm"]["logged_steps"] == 3
    with pytest.raises(SystemExit, match="overrides.yaml: missing"):
        mod.main([str(tmp_path / "empty"), "--out", str(tmp_path / "x.json")])
