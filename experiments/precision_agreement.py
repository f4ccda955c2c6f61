"""bf16-mixed vs fp32 descriptors of a trained checkpoint on its val split: agreement and top-1.

The same weights run the val database and queries twice, with ``precision=32-true`` and
``bf16-mixed``. Reported: the L2 difference between the two unit descriptors of every place (max, 99th
percentile, median); the tolerance ``tol`` = that max; and, over the queries whose fp32 top-1/top-2
descriptor-distance margin exceeds 10 x tol, how many keep the same top-1 in bf16 (k/n), plus the
top-1 agreement over all queries (k/n) and the fp32 and bf16 R@1 at the revisit radius on the same
queries.

    python experiments/precision_agreement.py CKPT [--out experiments/results/precision_agreement.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]


def descriptors(model, loader, precision: str) -> tuple[np.ndarray, np.ndarray]:
    from bevpr.data import keys

    model.precision = precision
    descs, idx = [], []
    with torch.inference_mode():
        for batch in loader:
            descs.append(model(batch)["descriptor"].numpy())
            idx.append(batch[keys.INDEX].numpy())
    return np.concatenate(descs), np.concatenate(idx)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", type=Path)
    p.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "precision_agreement.json")
    args = p.parse_args(argv)
    from bevpr.data.inputs import build_datamodule
    from bevpr.inference.checkpoint import load_place_model

    loaded = load_place_model(args.ckpt)
    model, cfg = loaded.model.eval(), OmegaConf.create(loaded.cfg)
    dm = build_datamodule(OmegaConf.merge(cfg.datamodule, {"data": cfg.data, "num_workers": 0}), model.input_spec)
    dm.setup("validate")
    loader = dm.val_dataloader()
    trained = getattr(model, "precision", "32-true")
    d32, idx = descriptors(model, loader, "32-true")
    d16, idx16 = descriptors(model, loader, "bf16-mixed")
    assert np.array_equal(idx, idx16)
    err = np.linalg.norm(d16 - d32, axis=1)
    tol = float(err.max())
    split = dm.val_set.split
    pos = {int(i): r for r, i in enumerate(idx)}
    q = np.array([pos[int(i)] for i in split.query_idx])
    db = np.array([pos[int(i)] for i in split.db_idx])

    def dists(a, b):
        return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)

    D32, D16 = dists(d32[q], d32[db]), dists(d16[q], d16[db])
    order = np.argsort(D32, axis=1)
    margin = D32[np.arange(len(q)), order[:, 1]] - D32[np.arange(len(q)), order[:, 0]]
    top32, top16 = order[:, 0], D16.argmin(1)
    sure = margin > 10 * tol
    revisit = float(cfg.data.get("revisit_radius", 2.0))
    qxy, dbxy = split.xy[split.query_idx], split.xy[split.db_idx]
    has_pos = (np.linalg.norm(qxy[:, None] - dbxy[None], axis=-1) <= revisit).any(1)
    hit32 = np.linalg.norm(dbxy[top32] - qxy, axis=1) <= revisit
    hit16 = np.linalg.norm(dbxy[top16] - qxy, axis=1) <= revisit
    report = {
        "checkpoint": str(args.ckpt),
        "trained_precision": trained,
        "places": int(len(idx)),
        "descriptor_l2_difference": {"max": tol, "p99": float(np.quantile(err, 0.99)), "median": float(np.median(err))},
        "tolerance": tol,
        "queries": int(len(q)),
        "margin_gt_10x_tol": {"n": int(sure.sum()), "same_top1": int((top32 == top16)[sure].sum())},
        "same_top1_all": {"k": int((top32 == top16).sum()), "n": int(len(q))},
        "val_R@1_fp32": {"k": int(hit32[has_pos].sum()), "n": int(has_pos.sum())},
        "val_R@1_bf16": {"k": int(hit16[has_pos].sum()), "n": int(has_pos.sum())},
        "load_average": list(os.getloadavg()),
        "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip(),
        "command": " ".join(["experiments/precision_agreement.py", *(argv if argv is not None else sys.argv[1:])]),
    }  # fmt: skip
    from bevpr.data.files import atomic_write_text

    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
