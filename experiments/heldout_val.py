"""Difficulty of the held-out condition sessions, measured on the VAL region only (how they were tuned).

    python experiments/heldout_val.py [--root DIR] [--out experiments/results/heldout_val.json]
    python experiments/heldout_val.py --ckpt RUN/checkpoints/best.ckpt [--sessions query night ...]

Renders (if needed) the val region of ``db`` and of every query session under ``data.world.sessions``
(``query`` and the held-out conditions), then scores a naive descriptor per session: grayscale 12x24
thumbnails of all views, concatenated in rig order, zero-mean, unit-norm, L2 nearest neighbour in the
val-region ``db`` frames; R@1 at 2 m over the val queries with a db frame within 2 m, as k/n with a
95% Wilson interval. With ``--ckpt``, also the checkpoint's val R@1 per session (``python -m
bevpr.evaluate split=val``, one session at a time, on this world). The test region is never rendered
or read here: the held-out settings were frozen from these numbers (docs/synthetic.md "Held-out
conditions").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
from omegaconf import OmegaConf
from scipy.spatial import cKDTree
from scipy.stats import binomtest

from bevpr.data.format import read_dataset
from bevpr.data.synthetic import ensure_synthetic

CONF = Path(__file__).resolve().parents[1] / "conf" / "data" / "synthetic.yaml"


def thumbs(session, hw=(12, 24)) -> np.ndarray:
    """(N, V * h * w) float32: grayscale thumbnails of all views, zero-mean, unit-norm."""
    out = []
    for i in range(len(session)):
        g = [
            cv2.resize(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY), hw[::-1], interpolation=cv2.INTER_AREA).ravel()
            for v in session.load_images(i)
        ]
        d = np.concatenate(g).astype(np.float32)
        d -= d.mean()
        out.append(d / max(float(np.linalg.norm(d)), 1e-6))
    return np.stack(out)


def model_val(ckpt: str, data_cfg, session: str) -> dict:
    """Val R@1 (2 m) of a checkpoint with ``session`` as the only val query session, on this world."""
    import tempfile

    from hydra import compose, initialize_config_dir

    from bevpr.evaluate import run_evaluation

    conf = str(CONF.parents[1])
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(conf, version_base="1.3"):
        cfg = compose("evaluate", overrides=[f"ckpt_path={ckpt}", "split=val", f"paths.output_dir={tmp}"])
        data = OmegaConf.merge(data_cfg, {"val": {"database": "db", "queries": [session]}})
        OmegaConf.set_struct(cfg, False)
        cfg.data = data
        m = run_evaluation(cfg)
    return {"R@1": round(m["val/R@1"], 4), "queries": int(m.get("val/queries_evaluated", -1))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=None, help="cache root (default: $BEVPR_DATA_ROOT/synthetic)")
    ap.add_argument("--radius", type=float, default=2.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ckpt", default=None, help="also evaluate this checkpoint on val, per session")
    ap.add_argument("--sessions", nargs="*", default=None, help="query sessions (default: all but db)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "heldout_val.json")
    args = ap.parse_args()
    d = OmegaConf.load(CONF)
    d.root = args.root or os.path.join(os.environ.get("BEVPR_DATA_ROOT", "data_cache"), "synthetic")
    queries = args.sessions or [n for n in d.world.sessions if n != "db"]
    t0 = time.time()
    root = ensure_synthetic(d, sessions=["db", *queries], regions=["val"], workers=args.workers)
    sessions = read_dataset(root)
    db = sessions["db"]
    D = thumbs(db)
    tree = cKDTree(db.xy)
    rows = {}
    for n in queries:
        q = sessions[n]
        has_pos = tree.query(q.xy)[0] <= args.radius
        top1 = np.argmin(((thumbs(q)[:, None] - D[None]) ** 2).sum(-1), axis=1)
        ok = (np.linalg.norm(q.xy - db.xy[top1], axis=1) <= args.radius) & has_pos
        k, m = int(ok.sum()), int(has_pos.sum())
        ci = binomtest(k, m).proportion_ci(0.95, method="wilson")
        rows[n] = {"k": k, "n": m, "R@1": round(k / m, 4), "wilson95": [round(ci.low, 4), round(ci.high, 4)]}
        print(f"{n:10s} naive R@1 {k}/{m} = {100 * k / m:5.1f}%  [{100 * ci.low:.1f}, {100 * ci.high:.1f}]")
    if args.ckpt:
        for n in queries:
            m = model_val(args.ckpt, d, n)
            rows[n]["model"] = {"ckpt": args.ckpt, **m}
            print(f"{n:10s} model R@1 {m['R@1']:.3f} over {m['queries']} queries")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {
        "what": "naive thumbnail R@1 at 2 m per query session, VAL region, db as database",
        "command": "python experiments/heldout_val.py",
        "commit": commit,
        "world_key": json.loads((root / "dataset.json").read_text())["key"],
        "seed": int(d.seed),
        "sessions": rows,
        "wall_s": round(time.time() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
