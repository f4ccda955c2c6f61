"""Localization results of a checkpoint: metric pose, re-ranking, confidence, sequence filter, timings.

    python experiments/localization_results.py --checkpoint /work/runs/final/default/seed0/checkpoints/best.ckpt \
        --out experiments/localization_results.json

Embeddings come from the resumable cache of :mod:`localization_embed` (embedded once per session and
region; a missing one is embedded first). Maps: the ``db`` session of the checkpoint's world over the
queries' region (val queries in the val map, test queries in the test map; as ``bevpr.evaluate``).
Every setting is chosen on the ``query`` session's val region, then applied unchanged to test:

- pose settings (``whiten``, ``window_taper``, ``iterations``, ``fuse_radius_m``, ``fuse_beta``): the grid
  point with the most val queries within 2 m and 5 deg, ties broken by the smaller
  ``median position error / 0.3 m + median heading error / 1 deg`` over correct retrievals;
- the HMM sequence filter (``sequence=hmm``) and the translation gain likewise on val.

Variants on ``query`` test: ``retrieval`` (top-1 map frame + polar heading), ``pose`` (metric pose of the
top-1), ``pose_rerank`` (top-k re-ranked by the BEV correlation peak), ``pose_rerank_fused`` (the chosen
default: candidates near the chosen one averaged), ``..._hmm`` and ``..._gain``. Re-ranking's effect on
R@1 is measured on every benchmark session (exact McNemar test on the same queries). Confidence:
fitted on val (:func:`bevpr.inference.confidence.calibrate`: where every val query succeeds, each
query's best other place is added as the failure a wrong re-ranking would give), precision-recall on test. Timings: CPU time per query on one thread, descriptor and pose
measured interleaved on the same test batches in this process.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from localization_embed import DEFAULT_CACHE, cache_for, checkpoint_sha1, load_or_embed
from localization_report import render_markdown

from bevpr.data.files import atomic_write_text
from bevpr.evaluation.localization import errors, share_at_precision, success
from bevpr.evaluation.statistics import mcnemar_exact, wilson_interval
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.inference import Localizer
from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.calibration import fit_translation_gain
from bevpr.inference.confidence import calibrate
from bevpr.inference.map import LocalizationMap
from bevpr.inference.pose import PoseConfig
from bevpr.inference.sequence import SequenceConfig, apply_choice, filter_sequence
from bevpr.models.yaw import estimate_yaw

SESSIONS = ["query", "night", "fog", "change", "reversed", "rot1deg", "rot2deg", "rot4deg"]
SESSIONS += ["trans10cm", "trans25cm", "trans50cm", "sync20ms", "sync50ms", "sync100ms"]
POSE_GRID = {"whiten": (0.1, 0.25, 0.5), "window_taper": (0.2, 0.3), "iterations": (1, 2)}
FUSE_GRID = [(0.0, 0.0)] + [(r, b) for r in (1.5, 3.0) for b in (50.0, 100.0)]
HMM_GRID = [
    SequenceConfig(window=w, motion_sigma_m=sg, peak_weight=pw)
    for w in (3, 5)
    for sg in (2.0, 5.0)
    for pw in (10.0, 30.0, 100.0)
]


def count(ok: np.ndarray) -> dict:
    k, n = int(ok.sum()), int(len(ok))
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "share": k / max(n, 1), "ci95": [lo, hi]}


def make_map(loc: Localizer, e: dict, dims: int) -> LocalizationMap:
    """The map of a cached db entry, as the map builder makes it (PCA of the first 128 frames' BEVs)."""
    proj = BEVProjection.fit(e["bev"][:128].float(), dims)
    m = LocalizationMap(
        descriptors=e["descriptor"].numpy(),
        positions=e["xy"].numpy(),
        yaws=e["yaw"].numpy(),
        frame_ids=e["frame_ids"].numpy(),
        frames=e["frames"].numpy(),
        session="db",
        region=e["region"],
        dataset_root=e["root"],
        fingerprint=loc.fingerprint(),
        bev=proj.project(e["bev"].float()).to(torch.float16).numpy(),
        bev_projection=proj,
    )
    m.full_bev = e["bev"]  # for the retrieval-only polar heading
    return m


def localize(loc: Localizer, m: LocalizationMap, q: dict, top_k: int, pose: PoseConfig | None, rerank: bool):
    """Results of every query of a cached entry; the retrieval variant gets the polar heading of its top-1."""
    loc.map, loc.pose, loc.rerank = m, pose, rerank
    results = []
    for s in range(0, len(q["descriptor"]), 16):
        bev = None if pose is None else q["bev"][s : s + 16].float()
        results += loc.localize_embedded(q["descriptor"][s : s + 16], None, top_k, bev=bev)
    if pose is None:  # polar heading of the top-1: the model's own polar resampling of the full BEVs
        R, S = loc.model.num_rings, loc.model.num_sectors
        top1 = np.array([r.db_indices[0] for r in results])
        rel = estimate_yaw(
            cartesian_to_polar(q["bev"].float(), R, S), cartesian_to_polar(m.full_bev[top1].float(), R, S)
        )
        for r, y in zip(results, rel.numpy().astype(np.float64)):
            r.relative_yaw, r.heading = float(y), float(math.remainder(r.db_yaw + y, 2 * math.pi))
    return results


def post_process(results, q: dict, m, seq_cfg=None, fuse=None):
    """A copy of pose results with the HMM choice and / or candidate fusion (radius m, beta) applied."""
    res = copy.deepcopy(results)
    choice = np.array([r.map_rank for r in res])
    if seq_cfg is not None:
        choice = filter_sequence(res, q["timestamps_us"].numpy(), seq_cfg)
    apply_choice(res, choice, m.yaws, None if fuse is None or fuse[0] <= 0 else fuse)
    return res


def summarize(results, q: dict, m, radius: float = 2.0) -> dict:
    xy, yaw = q["xy"].numpy(), q["yaw"].numpy()
    pe, he = errors(results, xy, yaw)
    chosen = np.array([r.db_indices[r.map_rank] for r in results])
    top1 = np.array([r.db_indices[0] for r in results])
    has_match = np.linalg.norm(xy[:, None] - m.positions[None], axis=2).min(1) <= radius
    retrieved_ok = (np.linalg.norm(m.positions[chosen] - xy, axis=1) <= radius) & has_match
    top1_ok = (np.linalg.norm(m.positions[top1] - xy, axis=1) <= radius) & has_match
    ok = success(pe, he, radius, 5.0)
    med = lambda a: float(np.median(a)) if len(a) else float("nan")  # noqa: E731
    return {
        "queries": len(results),
        "queries_with_a_map_place_within_2m": int(has_match.sum()),
        "R@1_chosen_frame_within_2m": count(retrieved_ok[has_match]),
        "R@1_descriptor_top1_within_2m": count(top1_ok[has_match]),
        "correct_retrieval": {
            "n": int(retrieved_ok.sum()),
            "median_position_error_m": med(pe[retrieved_ok]),
            "median_heading_error_deg": med(he[retrieved_ok]),
            "p75_position_error_m": float(np.percentile(pe[retrieved_ok], 75)) if retrieved_ok.any() else math.nan,
        },
        "all": {"median_position_error_m": med(pe), "median_heading_error_deg": med(he)},
        "within_2m_5deg": count(ok),
        "_ok": ok,
        "_retrieved_ok": retrieved_ok,
        "_top1_ok": top1_ok,
    }


def score(s: dict) -> tuple:
    """Selection key on val: successes, then the errors relative to the targets (0.3 m, 1 deg)."""
    c = s["correct_retrieval"]
    return (s["within_2m_5deg"]["k"], -(c["median_position_error_m"] / 0.3 + c["median_heading_error_deg"] / 1.0))


def tune_pose(loc, m, q, top_k, grid=None, source="image"):
    """Grid search on val -> (PoseConfig with the chosen fusion, the grid's rows); ``grid``: pose.bev_grid_size,
    ``source``: pose.bev_source."""
    rows, best = [], None
    for values in itertools.product(*POSE_GRID.values()):
        kw = dict(zip(POSE_GRID, values), bev_grid_size=grid, bev_source=source)
        res = localize(loc, m, q, top_k, PoseConfig(**kw), True)
        for r, b in FUSE_GRID:
            s = summarize(post_process(res, q, m, fuse=(r, b)), q, m)
            rows.append({**kw, "fuse_radius_m": r, "fuse_beta": b, "score": list(score(s))})
            if best is None or score(s) > best[0]:
                best = (score(s), {**kw, "fuse_radius_m": r, "fuse_beta": b if r > 0 else 50.0})
    return PoseConfig(**best[1]), rows


def tune_hmm(results, q, m, fuse):
    best = None
    for g in HMM_GRID:
        sc = score(summarize(post_process(results, q, m, seq_cfg=g, fuse=fuse), q, m))
        if best is None or sc > best[0]:
            best = (sc, g)
    return best[1]


def timings(loc, m, q_entry, pose: PoseConfig, top_k: int, batches: int = 8) -> dict:
    """CPU ms per query on one thread, interleaved on the same test batches: descriptor (forward with the
    model's BEV), retrieval alone, retrieval + pose for the top-k. With ``pose.bev_grid_size`` the finer
    pose BEV is one more encoder pass: timed as the forward with it minus the forward without it, on the
    same batch, and counted in ``pose``."""
    ds = loc.dataset(q_entry["root"], q_entry["session"], q_entry["region"])
    loc.map, loc.pose = m, pose
    finer = loc.pose_bev_encoder() is not None
    t = {"descriptor": 0.0, "retrieval": 0.0, "retrieval_plus_pose": 0.0, "pose_bev_pass": 0.0}
    n = 0
    for i, batch in enumerate(loc._loader(ds, 16, 0)):
        if i >= batches:
            break
        loc.pose = pose
        c = time.process_time()
        out = loc.embed(batch, want_bev=not finer)
        d = time.process_time() - c
        t["descriptor"] += d
        if finer:
            c = time.process_time()
            out = loc.embed(batch, want_bev=True)
            t["pose_bev_pass"] += time.process_time() - c - d
        for key, p in (("retrieval", None), ("retrieval_plus_pose", pose)):
            loc.pose, loc.rerank = p, p is not None
            c = time.process_time()
            loc.localize_embedded(out["descriptor"], None, top_k, bev=None if p is None else out["bev"])
            t[key] += time.process_time() - c
        n += len(out["descriptor"])
    ms = {k: 1e3 * v / n for k, v in t.items()}
    ms["pose"] = ms["retrieval_plus_pose"] - ms["retrieval"] + ms["pose_bev_pass"]
    ms["pose_share_of_descriptor"] = ms["pose"] / ms["descriptor"]
    ms["queries"] = n
    return ms


def public(s: dict) -> dict:
    return {k: v for k, v in s.items() if not k.startswith("_")}


def write(out: dict, path: Path) -> None:
    atomic_write_text(path, json.dumps(out, indent=1, default=float))
    atomic_write_text(path.with_suffix(".md"), render_markdown(out))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--sessions", nargs="+", default=SESSIONS, help="test-region sessions for the re-ranking table")
    ap.add_argument("--top-k", type=int, default=5)
    ap.add_argument("--bev-dims", type=int, default=8)
    ap.add_argument("--pose-grid", type=int, default=None, help="pose.bev_grid_size (default: the encoder's grid)")
    ap.add_argument("--bev-source", default="image", choices=("image", "lidar"), help="pose.bev_source")
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--out", default="experiments/localization_results.json")
    ap.add_argument("--render-only", action="store_true", help="rewrite the .md from an existing --out json")
    a = ap.parse_args(argv)
    out_path = Path(a.out)
    if a.render_only:
        atomic_write_text(out_path.with_suffix(".md"), render_markdown(json.loads(out_path.read_text())))
        return
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    t0 = time.time()
    loc = Localizer.from_checkpoint(a.checkpoint, pose=PoseConfig(bev_grid_size=a.pose_grid, bev_source=a.bev_source))
    sha = checkpoint_sha1(loc.checkpoint_path)
    ck = torch.load(loc.checkpoint_path, map_location="cpu", weights_only=False)
    cache = cache_for(Path(a.cache), a.pose_grid, a.bev_source)
    entry = lambda s, r: load_or_embed(loc, sha, s, r, cache)  # noqa: E731
    maps = {r: make_map(loc, entry("db", r), a.bev_dims) for r in ("val", "test")}
    qv, qt = entry("query", "val"), entry("query", "test")
    out = {
        "command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip(),
        "checkpoint": loc.checkpoint_path,
        "checkpoint_epoch": int(ck.get("epoch", -1)),
        "checkpoint_sha1": sha,
        "world": str(Path(qt["root"]).parents[1]),
        "map": {
            "session": "db",
            "frames": {r: len(m) for r, m in maps.items()},
            "bev_dims": maps["test"].bev_projection.dims,
            "bev_grid": int(maps["test"].bev.shape[-1]),
            "bev_source": a.bev_source,
            "bev_explained_variance": maps["test"].bev_projection.explained,
            "bev_kb_per_place": maps["test"].bev[0].nbytes / 1024,
        },
        "top_k": a.top_k,
        "threads": 1,
        "load_average_start": os.getloadavg(),
        "variants": {},
    }
    # 1. settings on val
    pose, grid_rows = tune_pose(loc, maps["val"], qv, a.top_k, a.pose_grid, a.bev_source)
    fuse = (pose.fuse_radius_m, pose.fuse_beta)
    no_fuse = dataclasses.replace(pose, fuse_radius_m=0.0)
    val_rerank = localize(loc, maps["val"], qv, a.top_k, no_fuse, True)
    gain = fit_translation_gain(val_rerank, qv["xy"].numpy(), maps["val"].positions, maps["val"].yaws)
    seq = tune_hmm(val_rerank, qv, maps["val"], fuse)
    out["tuned_on_val"] = {"pose": dataclasses.asdict(pose), "sequence": vars(seq), "translation_gain": gain}
    out["pose_grid_on_val"] = grid_rows
    # 2. variants on val and test
    per = {}
    for region, m, q in (("val", maps["val"], qv), ("test", maps["test"], qt)):
        base = {
            "retrieval": localize(loc, m, q, a.top_k, None, False),
            "pose": localize(loc, m, q, a.top_k, no_fuse, False),
            "pose_rerank": localize(loc, m, q, a.top_k, no_fuse, True),
        }
        gained = localize(loc, m, q, a.top_k, dataclasses.replace(no_fuse, translation_gain=gain), True)
        base["pose_rerank_fused"] = post_process(base["pose_rerank"], q, m, fuse=fuse)
        base["pose_rerank_fused_hmm"] = post_process(base["pose_rerank"], q, m, seq_cfg=seq, fuse=fuse)
        base["pose_rerank_fused_gain"] = post_process(gained, q, m, fuse=fuse)
        for v, res in base.items():
            per[(region, v)] = (res, summarize(res, q, m))
    for v in (
        "retrieval",
        "pose",
        "pose_rerank",
        "pose_rerank_fused",
        "pose_rerank_fused_hmm",
        "pose_rerank_fused_gain",
    ):
        (vres, vs), (tres, ts) = per[("val", v)], per[("test", v)]
        if v != "retrieval":
            cm = calibrate(vres, qv["xy"].numpy(), qv["yaw"].numpy())
            ts["confidence"] = {
                "fitted_on": f"query:val ({cm.meta['calibration_successes']}/{cm.meta['calibration_queries']} "
                f"successes; {cm.meta['alternatives_added']} alternative answers added)",
                "weights": dict(zip(cm.names, cm.weights.round(3).tolist())),
                "share_within_2m_5deg_at_precision": share_at_precision(cm.predict(tres), ts["_ok"]),
            }
        out["variants"][v] = {"test": public(ts), "val": public(vs)}
    t = lambda v: per[("test", v)][1]  # noqa: E731
    out["paired_tests_test"] = {
        "rerank_vs_top1_R@1": mcnemar_exact(t("pose_rerank")["_retrieved_ok"], t("pose")["_retrieved_ok"]),
        "pose_vs_retrieval_within_2m_5deg": mcnemar_exact(t("pose")["_ok"], t("retrieval")["_ok"]),
        "fused_vs_rerank_within_2m_5deg": mcnemar_exact(t("pose_rerank_fused")["_ok"], t("pose_rerank")["_ok"]),
        "hmm_vs_no_hmm_R@1": mcnemar_exact(
            t("pose_rerank_fused_hmm")["_retrieved_ok"], t("pose_rerank_fused")["_retrieved_ok"]
        ),
        "hmm_vs_no_hmm_within_2m_5deg": mcnemar_exact(t("pose_rerank_fused_hmm")["_ok"], t("pose_rerank_fused")["_ok"]),
    }
    out["timings_cpu_ms_per_query"] = timings(loc, maps["test"], qt, pose, a.top_k)
    write(out, out_path)  # the query-session results first; the per-session table follows
    # 3. re-ranking on every benchmark session (test region), the chosen settings, confidence from query:val
    cm = calibrate(per[("val", "pose_rerank_fused")][0], qv["xy"].numpy(), qv["yaw"].numpy())
    out["sessions"] = {}
    for s in a.sessions:
        q = qt if s == "query" else entry(s, "test")
        res = localize(loc, maps["test"], q, a.top_k, no_fuse, True)
        fused = post_process(res, q, maps["test"], fuse=fuse)
        sm = summarize(fused, q, maps["test"])
        sm["rerank_vs_top1_R@1"] = mcnemar_exact(sm["_retrieved_ok"], sm["_top1_ok"])
        sm["share_within_2m_5deg_at_precision"] = share_at_precision(cm.predict(fused), sm["_ok"])
        out["sessions"][s] = public(sm)
        write(out, out_path)
        print(s, sm["R@1_descriptor_top1_within_2m"]["k"], "->", sm["R@1_chosen_frame_within_2m"]["k"], flush=True)
    out["load_average_end"] = os.getloadavg()
    out["wall_s"] = time.time() - t0
    write(out, out_path)


if __name__ == "__main__":
    main()
