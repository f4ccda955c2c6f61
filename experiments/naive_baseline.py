"""Naive place-recognition baseline on exactly the model evaluation's split.

Descriptor: small grayscale thumbnails of every camera view, concatenated in rig order, zero-mean and
unit-norm; retrieval by L2. The split is the one ``bevpr.evaluate`` uses: the test (or val) region of
``data.test.database`` against each session of ``data.test.queries``, the same revisit radius and the same
exclusion of queries without a database place within it (``PlaceDataModule`` +
:func:`bevpr.evaluation.split_eval.evaluate_split`). Writes a results file (``--out``, default
``experiments/results/naive_baseline.json``; bevpr results schema) and the run files
(``test_metrics.json``, ``test_summary.json``, ``test_queries.csv``) into ``--run-dir`` when given, so that
``python -m bevpr.compare`` can pair it with a model's evaluation. Also reports, for the main session, R@1 of
queries whose nearest database frame was driven in the same / the opposite direction.

    python experiments/naive_baseline.py                                  # default synthetic world
    python experiments/naive_baseline.py --override data.test.queries=[query,night] --run-dir outputs/naive
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from bevpr.data.datamodule import PlaceDataModule
from bevpr.evaluation.split_eval import evaluate_split
from bevpr.reporting.results import markdown_table, results_doc, summary_rows, write_results
from bevpr.reporting.run_files import session_summary, write_stage_files

ROOT = Path(__file__).resolve().parents[1]


def thumbnails(split, size_hw: tuple[int, int]) -> np.ndarray:
    """(N, V * h * w) float32 descriptors of a split's frames: grayscale thumbnails, zero-mean, unit-norm."""
    h, w = size_hw
    out = []
    for i in range(len(split)):  # one image read per frame and camera: I/O bound
        views = split.sessions[split.session_id[i]].load_images(int(split.frame[i]))
        g = [cv2.resize(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY), (w, h), interpolation=cv2.INTER_AREA) for v in views]
        d = np.concatenate([x.ravel() for x in g]).astype(np.float32)
        d -= d.mean()
        out.append(d / max(float(np.linalg.norm(d)), 1e-6))
    return np.stack(out)


def direction_breakdown(split, ev) -> dict:
    """R@1 of the evaluated queries whose nearest database frame was driven the same / the opposite way."""
    db = ev.db_index
    _, nn = cKDTree(split.xy[db]).query(ev.xy)
    rev = np.abs(np.angle(np.exp(1j * (ev.yaw - split.yaw[db][nn])))) > np.pi / 2
    has = ev.result.queries["has_positive"]
    ok = ev.result.queries["top1_correct"]
    out = {"reversed_share": float(rev[has].mean())}
    for name, m in (("same_direction", has & ~rev), ("reversed", has & rev)):
        out[f"R@1_{name}"] = {"k": int(ok[m].sum()), "n": int(m.sum())}
    return out


def data_config(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        return compose("train", overrides=overrides).data


def run(data, part: str, thumb: tuple[int, int], out: Path, run_dir: Path | None) -> dict:
    """Evaluate the baseline on the ``part`` (test / val) split of the data config ``data``."""
    dm = PlaceDataModule(data, num_workers=0, input="images")
    dm.setup("test" if part == "test" else "validate")
    split = (dm.test_set if part == "test" else dm.val_set).split
    desc = thumbnails(split, thumb)
    evals = evaluate_split(split, np.arange(len(split)), desc, revisit_radius=dm.revisit_radius, stage=part)
    if run_dir is not None:
        write_stage_files(run_dir, part, evals)
    rows = summary_rows(f"naive thumbnails {thumb[0]}x{thumb[1]}", {n: session_summary(ev) for n, ev in evals.items()})
    main = next(iter(evals))
    rows[0]["directions"] = direction_breakdown(split, evals[main])
    cmd = "python experiments/naive_baseline.py " + " ".join(sys.argv[1:])
    doc = results_doc(
        f"Naive baseline (grayscale thumbnails, L2), {part} region",
        rows,
        note=f"same split as bevpr.evaluate: database {data[part].database}, revisit radius {dm.revisit_radius:g} m",
        command=cmd.strip(),
    )
    doc["dataset"] = {"name": data.get("name"), "root": str(dm.root), "part": part}
    write_results(out, doc)
    print(markdown_table(doc))
    print(f"main session directions: {rows[0]['directions']}")
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the train config (data.*)")
    ap.add_argument("--split", choices=["test", "val"], default="test")
    ap.add_argument("--thumb", type=int, nargs=2, default=[12, 24], metavar=("H", "W"))
    ap.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "naive_baseline.json")
    ap.add_argument("--run-dir", type=Path, default=None, help="also write test_metrics/summary/queries here")
    args = ap.parse_args()
    run(data_config(args.override), args.split, tuple(args.thumb), args.out, args.run_dir)


if __name__ == "__main__":
    main()
