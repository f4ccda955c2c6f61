"""Training curves of finished runs, from their TensorBoard event files, as a small JSON per run.

For each run folder (``<run>/tensorboard/events.out.tfevents.*``) the script reads the scalars below and writes
``curves.json``: per tag the (step, value) pairs, and for the per-step tags the mean over each epoch (steps
between two ``epoch`` boundaries). The per-epoch triplet loss and the mean positive / negative distances of the
mined triplets show whether a run left the collapsed start (every descriptor alike: d(a, p) = d(a, n), loss =
the margin), which the final recall alone does not.

    python experiments/training_curves.py RUN [RUN ...] [--out-dir DIR]

``--out-dir``: write ``DIR/<run folder name>/curves.json`` (or, with several runs sharing a name, the run's last
two path parts) instead of into the run folder.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bevpr.data.files import atomic_write_text

PER_STEP = (
    "train/triplet_loss",
    "train/yaw_loss",
    "train/pos_dist",
    "train/neg_dist",
    "train/active_triplets",
    "train/grad_norm",
)
PER_EPOCH = ("train/loss_epoch", "val/R@1")


def read_curves(run: Path) -> dict:
    """{"scalars": {tag: [[step, value], ...]}, "epoch_means": {tag: [mean per epoch]}} of one run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = run / "tensorboard"
    if not any(tb.glob("events.out.tfevents.*")):
        raise SystemExit(f"{tb}: no TensorBoard event files (expected a run folder of python -m bevpr.train)")
    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})
    acc.Reload()
    have = set(acc.Tags()["scalars"])
    scalars = {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in (*PER_STEP, *PER_EPOCH) if t in have}
    # the last step of each epoch: the steps at which train/loss_epoch was logged
    ends = [s for s, _ in scalars.get("train/loss_epoch", [])]
    means = {}
    for t in PER_STEP:
        if t not in scalars or not ends:
            continue
        per_epoch, lo = [], -1
        for end in ends:
            vals = [v for s, v in scalars[t] if lo < s <= end]
            per_epoch.append(sum(vals) / len(vals) if vals else None)
            lo = end
        means[t] = per_epoch
    return {"run": str(run), "scalars": scalars, "epoch_means": means}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--out-dir", type=Path, default=None)
    args = p.parse_args(argv)
    names = [r.name for r in args.runs]
    for run in args.runs:
        curves = read_curves(run)
        if args.out_dir is None:
            dest = run
        else:
            dest = args.out_dir / (run.name if names.count(run.name) == 1 else Path(run.parent.name) / run.name)
        dest.mkdir(parents=True, exist_ok=True)
        atomic_write_text(dest / "curves.json", json.dumps(curves, indent=1) + "\n")
        loss = curves["epoch_means"].get("train/triplet_loss", [])
        print(f"{dest / 'curves.json'}: triplet loss per epoch " + ", ".join(f"{v:.3f}" for v in loss if v is not None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
