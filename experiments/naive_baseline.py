"""Naive place-recognition baseline on a prepared place dataset (default: the synthetic world).

Descriptor: small grayscale thumbnails of every camera view, concatenated in rig order, zero-mean
and unit-norm; retrieval by L2 distance. Prints Recall@1 (2 m) of the query session against the
database session, per region and overall, and the share of query frames whose geographically
nearest database frame was driven in the opposite direction (|heading difference| > 90 deg).

    python experiments/naive_baseline.py                        # prepares data=synthetic if needed
    python experiments/naive_baseline.py --root data_cache/synthetic/<key> --thumb 8 16
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from bevpr.data.format import read_dataset


def thumbnails(session, size_hw: tuple[int, int]) -> np.ndarray:
    """(N, V * h * w) float32 descriptors: grayscale thumbnails of all views, zero-mean, unit-norm."""
    h, w = size_hw
    out = []
    for i in range(len(session)):
        views = session.load_images(i)
        g = [cv2.resize(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY), (w, h), interpolation=cv2.INTER_AREA) for v in views]
        d = np.concatenate([x.ravel() for x in g]).astype(np.float32)
        d -= d.mean()
        out.append(d / max(float(np.linalg.norm(d)), 1e-6))
    return np.stack(out)


def evaluate(root: Path, db: str, query: str, radius: float, thumb: tuple[int, int]) -> dict:
    sessions = read_dataset(root, [db, query])
    S_db, S_q = sessions[db], sessions[query]
    D_db, D_q = thumbnails(S_db, thumb), thumbnails(S_q, thumb)
    tree = cKDTree(S_db.xy)
    dist_geo, nn_geo = tree.query(S_q.xy)
    has_pos = dist_geo <= radius
    # descriptor nearest neighbour (L2)
    d2 = (D_q**2).sum(1)[:, None] + (D_db**2).sum(1)[None] - 2 * D_q @ D_db.T
    top1 = np.argmin(d2, axis=1)
    correct = np.linalg.norm(S_q.xy - S_db.xy[top1], axis=1) <= radius
    dyaw = np.abs(np.angle(np.exp(1j * (S_q.yaw - S_db.yaw[nn_geo]))))
    rev = dyaw > np.pi / 2
    res = {"root": str(root), "db": db, "query": query, "radius_m": radius, "thumb_hw": list(thumb)}
    for name in ("all", "train", "val", "test"):
        m = has_pos & ((S_q.regions == name) if name != "all" else (S_q.regions != "buffer"))
        res[name] = {
            "queries": int(m.sum()),
            "R@1": round(float(correct[m].mean()), 4) if m.any() else None,
            "R@1_same_direction": round(float(correct[m & ~rev].mean()), 4) if (m & ~rev).any() else None,
            "R@1_reversed": round(float(correct[m & rev].mean()), 4) if (m & rev).any() else None,
            "reversed_share": round(float(rev[m].mean()), 4) if m.any() else None,
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=None, help="prepared dataset root (default: data=synthetic cache)")
    ap.add_argument("--db", default="db")
    ap.add_argument("--query", default="query")
    ap.add_argument("--radius", type=float, default=2.0)
    ap.add_argument("--thumb", type=int, nargs=2, default=[12, 24], metavar=("H", "W"))
    ap.add_argument("--override", nargs="*", default=[], help="Hydra overrides of the data config (no --root)")
    args = ap.parse_args()
    root = args.root
    if root is None:
        from hydra import compose, initialize_config_dir

        from bevpr.data.synthetic import ensure_synthetic

        conf = Path(__file__).resolve().parents[1] / "conf"
        with initialize_config_dir(str(conf), version_base="1.3"):
            cfg = compose("prepare", overrides=["data=synthetic", *args.override])
        root = ensure_synthetic(cfg.data)
    print(json.dumps(evaluate(root, args.db, args.query, args.radius, tuple(args.thumb)), indent=1))


if __name__ == "__main__":
    main()
