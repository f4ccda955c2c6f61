"""Scan Context (Kim and Kim, IROS 2018): a training-free LiDAR place-recognition baseline.

A scan (points in the body frame, metres; the body origin is on the ground) becomes an (Nr, Ns) polar grid
around the sensor, each bin holding the maximum point height in it (0 when empty): ``num_rings`` rings of
``max_range / num_rings`` metres, ``num_sectors`` sectors of 2 pi / Ns radians counter-clockwise from the body
+x axis. Retrieval is two-stage, as in the paper:

1. the **ring key** (the occupancy ratio of each ring, rotation invariant) proposes the ``num_candidates``
   nearest database scans (L2);
2. those are re-ranked by the **Scan Context distance**, minimised over every column (sector) shift n:

       d(q, c) = min_n 1 - mean_j cos(q_j, c_{j - n})     (over the columns j non-empty in both)

   computed for all shifts at once by circular cross-correlation (FFT along sectors). The minimising n is
   the relative yaw in sectors: a scan rotated by k sectors has distance ~0 at shift k.

The remaining ranks (beyond the candidates, up to the evaluation's depth) follow the ring-key order. The
ranking goes through :func:`bevpr.evaluation.retrieval.evaluate_retrieval` (``ranking=``), so the run folder
holds the same ``test_queries.csv`` / ``test_summary.json`` as a learned model and ``bevpr.compare`` pairs it.

    python -m bevpr.baselines.scan_context --out outputs/scan_context [train-config overrides, e.g. data.seed=7]
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScanContextParams:
    num_rings: int = 20
    num_sectors: int = 60
    max_range: float = 80.0  # metres
    height_offset: float = 0.0  # metres added to z (the body origin is on the ground: heights are >= 0)
    num_candidates: int = 10


def scan_context(points: np.ndarray, p: ScanContextParams = ScanContextParams()) -> np.ndarray:
    """(Nr, Ns) float32 Scan Context of one scan ``points`` (P, >= 3) x, y, z metres (body frame)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"scan_context: expected (P, >= 3) points, got shape {pts.shape}")
    r = np.hypot(pts[:, 0], pts[:, 1])
    keep = (r < p.max_range) & np.isfinite(r)
    az = np.mod(np.arctan2(pts[keep, 1], pts[keep, 0]), 2 * np.pi)
    ring = np.minimum((r[keep] / p.max_range * p.num_rings).astype(np.int64), p.num_rings - 1)
    sector = np.minimum((az / (2 * np.pi) * p.num_sectors).astype(np.int64), p.num_sectors - 1)
    h = np.maximum(pts[keep, 2] + p.height_offset, 0.0)
    out = np.zeros(p.num_rings * p.num_sectors)
    np.maximum.at(out, ring * p.num_sectors + sector, h)
    return out.reshape(p.num_rings, p.num_sectors).astype(np.float32)


def ring_key(sc: np.ndarray) -> np.ndarray:
    """(..., Nr) occupancy ratio of each ring of (..., Nr, Ns) Scan Contexts (rotation invariant)."""
    return (np.asarray(sc) > 0).mean(-1).astype(np.float32)


def sc_distance(q: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan Context distance and best shift of query contexts ``q`` (Q, Nr, Ns) against their candidates
    ``c`` (Q, C, Nr, Ns): (Q, C) distance in [0, 2] and (Q, C) shift n (sectors) with roll(c, n) ~ q."""
    q = np.asarray(q, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    ns = q.shape[-1]

    def unit_cols(x):
        norm = np.linalg.norm(x, axis=-2, keepdims=True)
        return np.where(norm > 0, x / np.where(norm > 0, norm, 1.0), 0.0), (norm[..., 0, :] > 0).astype(np.float64)

    qn, qv = unit_cols(q)
    cn, cv = unit_cols(c)
    # sum_j q_j . c_{j-n} for every n: irfft(F(q) conj(F(c))) along sectors, summed over rings
    num = np.fft.irfft(np.fft.rfft(qn, axis=-1)[:, None] * np.conj(np.fft.rfft(cn, axis=-1)), n=ns, axis=-1).sum(-2)
    valid = np.fft.irfft(np.fft.rfft(qv, axis=-1)[:, None] * np.conj(np.fft.rfft(cv, axis=-1)), n=ns, axis=-1)
    valid = np.rint(valid)
    sim = np.where(valid > 0, num / np.maximum(valid, 1.0), 0.0)  # (Q, C, Ns)
    shift = sim.argmax(-1)
    return 1.0 - np.take_along_axis(sim, shift[..., None], -1)[..., 0], shift


def rank(
    db_sc: np.ndarray, q_sc: np.ndarray, depth: int, num_candidates: int = 10, chunk: int = 256
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-stage ranking of every query: (neighbours (M, depth), distances (M, depth), top-1 shift (M,)).

    The first ``num_candidates`` ranks are the ring-key candidates sorted by Scan Context distance; the
    rest follow the ring-key order, with their ring-key distance + 2 (so distances increase with rank)."""
    from bevpr.evaluation.index import FlatL2Index

    n_db = len(db_sc)
    depth = min(int(depth), n_db)
    k = min(max(int(num_candidates), 1), n_db)
    index = FlatL2Index(db_sc.shape[1])  # ring keys: (N, Nr)
    index.add(ring_key(db_sc))
    rk_dist, rk_nn = index.search(ring_key(q_sc), max(depth, k))
    nn = rk_nn[:, :depth].copy()
    dist = rk_dist[:, :depth].astype(np.float64) + 2.0
    shift = np.zeros(len(q_sc), np.int64)
    for s in range(0, len(q_sc), chunk):  # chunks of queries bound the (chunk, k, Nr, Ns) memory
        cand = rk_nn[s : s + chunk, :k]
        d, sh = sc_distance(q_sc[s : s + chunk], db_sc[cand])
        order = np.argsort(d, axis=1, kind="stable")
        head = min(k, depth)
        nn[s : s + chunk, :head] = np.take_along_axis(cand, order, 1)[:, :head]
        dist[s : s + chunk, :head] = np.take_along_axis(d, order, 1)[:, :head]
        shift[s : s + chunk] = np.take_along_axis(sh, order[:, :1], 1)[:, 0]
        if k < depth:  # ranks k+1..depth: the ring-key order (candidates are its first k)
            nn[s : s + chunk, k:] = rk_nn[s : s + chunk, k:depth]
    return nn, dist, shift


def evaluate_scan_context(split, p: ScanContextParams = ScanContextParams(), **eval_kwargs) -> dict:
    """Per query session of an evaluation split, its :class:`~bevpr.evaluation.retrieval.SessionEval`."""
    from bevpr.evaluation.recall import one_percent_n
    from bevpr.evaluation.retrieval import evaluate_retrieval
    from bevpr.evaluation.split_eval import query_sessions, session_eval

    def contexts(idx):
        return np.stack(
            [scan_context(split.sessions[split.session_id[i]].load_scan(int(split.frame[i])), p) for i in idx]
        )

    db = split.db_idx
    db_sc = contexts(db)  # (N, Nr, Ns)
    n_values = list(eval_kwargs.get("n_values", (1, 5, 10, 25)))
    top_k = int(eval_kwargs.get("top_k", 10))
    depth = min(max([*n_values, one_percent_n(len(db)), top_k, 5]), len(db))
    db_ids = np.array([split.frame_name(int(i)) for i in db])
    out = {}
    for name, qs in query_sessions(split):
        q_sc = contexts(qs)
        nn, dist, _ = rank(db_sc, q_sc, depth, p.num_candidates)
        res = evaluate_retrieval(
            np.zeros((len(db), 1), np.float32),
            np.zeros((len(qs), 1), np.float32),
            split.xy[db],
            split.xy[qs],
            ranking=(nn, dist),
            **eval_kwargs,
        )
        out[name] = session_eval(split, name, res, qs, db, db_ids)
    return out


def _test_split(overrides: list[str]):
    """The test split of the train config composed with ``overrides`` (scans loaded), and that config."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bevpr.data.inputs import InputSpec, build_datamodule
    from bevpr.study.spec import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=list(overrides))
    OmegaConf.set_struct(cfg, False)
    cfg.datamodule.data = cfg.data
    spec = InputSpec("images", scans=True, polar_grid=(int(cfg.model.num_rings), int(cfg.model.num_sectors)))
    dm = build_datamodule(cfg.datamodule, spec)
    dm.setup("test")
    return dm.test_set.split, cfg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bevpr.baselines.scan_context", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="run folder (test_queries.csv, test_summary.json, ...)")
    for f, v in ScanContextParams().__dict__.items():
        ap.add_argument(f"--{f.replace('_', '-')}", type=type(v), default=v)
    ap.add_argument("overrides", nargs="*", help="train-config overrides selecting the data (data.seed=7, ...)")
    args = ap.parse_args(argv)
    import yaml
    from omegaconf import OmegaConf

    from bevpr.reporting.run_files import atomic_write_text, write_stage_files

    p = ScanContextParams(**{f: getattr(args, f) for f in ScanContextParams().__dict__})
    split, cfg = _test_split(args.overrides)
    cb = cfg.callbacks.recall
    evals = evaluate_scan_context(
        split,
        p,
        n_values=list(cb.n_values),
        radii=list(cb.radii),
        revisit_radius=float(cfg.data.revisit_radius),
        top_k=int(cb.csv_top_k),
    )
    write_stage_files(args.out, "test", evals)
    data = OmegaConf.to_container(cfg.data, resolve=True)
    atomic_write_text(
        args.out / "config.yaml", yaml.safe_dump({"method": "scan_context", "scan_context": p.__dict__, "data": data})
    )
    atomic_write_text(args.out / "run_label.txt", "scan_context\n")
    for name, ev in evals.items():
        k, n = ev.result.counts["R@1"]
        print(f"scan_context {name}: R@1 {100 * k / n:.1f} ({k}/{n})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
