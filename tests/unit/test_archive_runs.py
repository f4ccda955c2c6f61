"""experiments/studies/archive_runs.sh: which study runs it copies into the committed archive, and what of them."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "studies" / "archive_runs.sh"


def _run_folder(path: Path, finished: bool = True) -> None:
    path.mkdir(parents=True)
    (path / "config.yaml").write_text("seed: 0\n")
    (path / "test_summary.json").write_text("{}\n")
    if finished:  # test_queries.csv is written last: without it the run is still in flight
        (path / "test_queries.csv").write_text("query\n")
    (path / "checkpoints").mkdir()
    (path / "checkpoints" / "best.ckpt").write_bytes(b"\0" * 16)


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_archive_copies_trainings_evaluations_and_training_free_runs_without_checkpoints(tmp_path: Path) -> None:
    src, dst = tmp_path / "studies", tmp_path / "archive"
    _run_folder(src / "deformable_rgb-abc" / "seed0")
    _run_folder(src / "deformable_rgb-abc" / "seed0" / "eval" / "rot2")
    _run_folder(src / "deformable_rgb-abc" / "seed1", finished=False)
    _run_folder(src / "scan_context-def")  # training-free: no seed folder
    (src / "scan_context-def" / "run_label.txt").write_text("scan_context\n")
    _run_folder(src / "vanilla_rgb-xyz" / "seed0")  # sorted last, without the last optional file of the list

    out = subprocess.run(["bash", str(SCRIPT), str(src), str(dst)], capture_output=True, text=True, check=True)

    assert out.stdout.strip().endswith("4 runs")
    for run in (
        "deformable_rgb-abc/seed0",
        "deformable_rgb-abc/seed0/eval/rot2",
        "scan_context-def",
        "vanilla_rgb-xyz/seed0",
    ):
        assert (dst / run / "test_queries.csv").is_file(), run
        assert (dst / run / "config.yaml").read_text() == "seed: 0\n"
        assert not (dst / run / "checkpoints").exists(), f"{run}: checkpoints must stay out of the archive"
    assert (dst / "scan_context-def" / "run_label.txt").read_text() == "scan_context\n"
    assert not (dst / "deformable_rgb-abc" / "seed1").exists(), "an unfinished run must not be archived"
