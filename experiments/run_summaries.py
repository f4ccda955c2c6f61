"""One JSON summary of several training runs: their overrides, val R@1 per epoch and per-epoch training curves.

For each run folder (written by ``python -m bevpr.train``) the script reads the Hydra overrides
(``.hydra/overrides.yaml``), the val R@1 counts that the recall callback logged to ``train.log`` (one per
validation), and the per-step TensorBoard scalars of :mod:`training_curves` (epoch means, and the range of
``train/grad_norm``). Used for short diagnostic runs that are not archived whole (docs/design.md, "Gradient
clipping").

    python experiments/run_summaries.py RUN [RUN ...] --out experiments/results/NAME.json [--note TEXT]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import yaml
from training_curves import read_curves  # the sibling script (experiments/ is on sys.path when run as a script)

from bevpr.data.files import atomic_write_text

VAL_LINE = re.compile(r"val recall .*?R@1 (\d+)/(\d+)")


def summarize(run: Path) -> dict:
    """Overrides, val R@1 [k, n] per validation, epoch means and the gradient-norm range of one run folder."""
    overrides_file = run / ".hydra" / "overrides.yaml"
    log = run / "train.log"
    for f in (overrides_file, log):
        if not f.is_file():
            raise SystemExit(f"{f}: missing (is {run} a bevpr.train run folder?)")
    overrides = yaml.safe_load(overrides_file.read_text()) or []
    val = [[int(k), int(n)] for k, n in VAL_LINE.findall(log.read_text())]
    curves = read_curves(run)
    res = {
        "run": run.name,
        "overrides": [o for o in overrides if not o.startswith("hydra.")],
        "val_R@1": val,
        "epoch_means": curves["epoch_means"],
    }
    grad = [v for _, v in curves["scalars"].get("train/grad_norm", [])]
    if grad:
        res["grad_norm"] = {"logged_steps": len(grad), "min": min(grad), "max": max(grad), "first_10": grad[:10]}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    doc = {
        "command": " ".join(["python experiments/run_summaries.py", *(argv if argv is not None else sys.argv[1:])]),
        "note": args.note,
        "runs": [summarize(r) for r in args.runs],
    }
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    for r in doc["runs"]:
        print(r["run"], " ".join(r["overrides"]), "val R@1", r["val_R@1"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
