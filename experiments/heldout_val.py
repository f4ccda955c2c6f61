"""Difficulty of the held-out condition sessions, measured on the VAL region only (how they were tuned).

    python experiments/heldout_val.py [--root DIR] [--out experiments/results/heldout_val.json]
    python experiments/heldout_val.py --ckpt RUN/checkpoints/best.ckpt [--sessions query night ...]

Renders (if needed) the val region of ``db`` and of every query session under ``data.world.sessions``
(``query`` and the held-out conditions), then scores a naive descriptor per session: grayscale 12x24
thumbnails of all views, concatenated in rig order, zero-mean, unit-norm, L2 nearest neighbour in the
val-region ``db`` frames; and a naive LiDAR descriptor (:func:`scan_context`). R@1 at 2 m over the val
queries with a db frame within 2 m, as k/n with a 95% Wilson interval. With ``--ckpt``, also the checkpoint's val R@1 per session (``python -m
bevpr.evaluate split=val``, one session at a time, on this world). The test region is never rendered
or read here: the held-out settings were frozen from these numbers (docs/synthetic.md "Held-out
conditions").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from omegaconf import OmegaConf
from scipy.spatial import cKDTree
from scipy.stats import binomtest

from bevpr.data.files import atomic_write_text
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


def scan_context(session, bins=(16, 48), reach=32.0) -> np.ndarray:
    """(N, R * A // 2) float32 naive LiDAR descriptors, rotation invariant: the maximum point height per
    polar cell (R range bins to ``reach`` metres, A azimuth bins), then the magnitude of its Fourier
    transform along azimuth (a yaw of the rig only shifts the azimuth axis), zero-mean, unit-norm."""
    R, A = bins
    out = []
    for i in range(len(session)):
        p = session.load_scan(i)
        r = np.hypot(p[:, 0], p[:, 1])
        keep = r < reach
        ri = (r[keep] / reach * R).astype(int)
        ai = ((np.arctan2(p[keep, 1], p[keep, 0]) + np.pi) / (2 * np.pi) * A).astype(int) % A
        grid = np.zeros((R, A), np.float32)
        np.maximum.at(grid, (ri, ai), np.clip(p[keep, 2], 0, 8))
        d = np.abs(np.fft.rfft(grid, axis=1))[:, 1 : A // 2 + 1].ravel().astype(np.float32)
        d -= d.mean()
        out.append(d / max(float(np.linalg.norm(d)), 1e-6))
    return np.stack(out)


def recall_at_1(db, q, D_db, D_q, radius: float) -> dict:
    """R@1 (k/n, Wilson 95%) of L2 nearest neighbours over queries with a db frame within ``radius``."""
    has_pos = cKDTree(db.xy).query(q.xy)[0] <= radius
    top1 = np.argmin(((D_q[:, None] - D_db[None]) ** 2).sum(-1), axis=1)
    ok = (np.linalg.norm(q.xy - db.xy[top1], axis=1) <= radius) & has_pos
    k, m = int(ok.sum()), int(has_pos.sum())
    ci = binomtest(k, m).proportion_ci(0.95, method="wilson")
    return {"k": k, "n": m, "R@1": round(k / m, 4), "wilson95": [round(ci.low, 4), round(ci.high, 4)]}


def model_val(ckpt: str, data_cfg, sessions: list[str]) -> dict:
    """Val R@1 (2 m) per query session of a checkpoint on this world (one ``split=val`` evaluation)."""
    import tempfile

    from hydra import compose, initialize_config_dir

    import bevpr.evaluate as ev

    conf = str(CONF.parents[1])
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(conf, version_base="1.3"):
        cfg = compose("evaluate", overrides=[f"ckpt_path={ckpt}", "split=val", f"paths.output_dir={tmp}"])
        OmegaConf.set_struct(cfg, False)
        cfg.data = OmegaConf.merge(data_cfg, {"val": {"database": "db", "queries": list(sessions)}})
        ev.user_added_keys = lambda: ["data"]  # this world's data config replaces the checkpoint's (new keys too)
        m = ev.run_evaluation(cfg)
    return {s: {"R@1": round(m[f"val/{s}/R@1"], 4), "n": int(m[f"val/{s}/queries_evaluated"])} for s in sessions}


def markdown(result: dict) -> str:
    """The results as a Markdown table (k/n, percent, Wilson 95% interval per descriptor)."""

    def cell(r):
        return f"{r['k']}/{r['n']} = {100 * r['R@1']:.1f}% [{100 * r['wilson95'][0]:.1f}, {100 * r['wilson95'][1]:.1f}]"

    lines = [
        f"Val region, R@1 at 2 m against `db` (`{result['command']}`, commit {result['commit']}, world "
        f"`{result['world_key']}`, seed {result['seed']}; k/n and 95% Wilson interval):",
        "",
        "| session | naive images (thumbnails) | naive LiDAR (polar height FFT) |",
        "|---|---|---|",
    ]
    for n, r in result["sessions"].items():
        lines.append(f"| `{n}` | {cell(r['naive_images'])} | {cell(r['naive_lidar'])} |")
    return "\n".join(lines)


def write_docs(path: Path, result: dict) -> None:
    text = path.read_text()
    a, b = "<!-- heldout_val -->", "<!-- /heldout_val -->"
    if a not in text or b not in text:
        raise ValueError(f"{path}: no {a} ... {b} block to rewrite")
    head, rest = text.split(a, 1)
    atomic_write_text(path, head + a + "\n" + markdown(result) + "\n" + b + rest.split(b, 1)[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=None, help="cache root (default: $BEVPR_DATA_ROOT/synthetic)")
    ap.add_argument("--radius", type=float, default=2.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ckpt", default=None, help="also evaluate this checkpoint on val, per session")
    ap.add_argument("--sessions", nargs="*", default=None, help="query sessions (default: all but db)")
    ap.add_argument("--docs", type=Path, default=None, help="rewrite the table between <!-- heldout_val --> markers")
    ap.add_argument("--from-results", action="store_true", help="only rewrite --docs from --out (no rendering)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "heldout_val.json")
    args = ap.parse_args()
    if args.from_results:
        write_docs(args.docs, json.loads(args.out.read_text()))
        return
    d = OmegaConf.load(CONF)
    d.root = args.root or os.path.join(os.environ.get("BEVPR_DATA_ROOT", "data_cache"), "synthetic")
    queries = args.sessions or [n for n in d.world.sessions if n != "db"]
    t0 = time.time()
    root = ensure_synthetic(d, sessions=["db", *queries], regions=["val"], workers=args.workers)
    sessions = read_dataset(root)
    db = sessions["db"]
    D_img, D_lidar = thumbs(db), scan_context(db)
    rows = {}
    for n in queries:
        q = sessions[n]
        rows[n] = {
            "naive_images": recall_at_1(db, q, D_img, thumbs(q), args.radius),
            "naive_lidar": recall_at_1(db, q, D_lidar, scan_context(q), args.radius),
        }
        a, b = rows[n]["naive_images"], rows[n]["naive_lidar"]
        print(
            f"{n:10s} naive images R@1 {a['k']}/{a['n']} = {100 * a['R@1']:5.1f}%   lidar {b['k']}/{b['n']} = {100 * b['R@1']:5.1f}%"
        )
    if args.ckpt:
        for n, m in model_val(args.ckpt, d, queries).items():
            rows[n]["model"] = {"ckpt": args.ckpt, **m}
            print(f"{n:10s} model R@1 {100 * m['R@1']:.1f}% over {m['n']} queries")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {
        "what": "R@1 at 2 m per query session, VAL region, db as database: naive image thumbnails, naive LiDAR polar-height FFT",
        "command": " ".join(["python experiments/heldout_val.py", *sys.argv[1:]]),
        "commit": commit,
        "world_key": json.loads((root / "dataset.json").read_text())["key"],
        "seed": int(d.seed),
        "sessions": rows,
        "wall_s": round(time.time() - t0, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
    print(f"written {args.out}")
    if args.docs:
        write_docs(args.docs, result)


if __name__ == "__main__":
    main()
