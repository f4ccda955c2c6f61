"""Localization results of a checkpoint: metric pose, re-ranking, confidence, sequence filter, timings.

    python experiments/localization_results.py --checkpoint /work/runs/default-seed0-oldworld \
        --root /work/data_cache/synthetic/<world> --out experiments/localization_results.json

One embedding pass (map: every frame of the database session; queries: the query session's val and
test regions), then every variant from the same embeddings through :meth:`Localizer.localize_embedded`:

- ``retrieval``: the top-1 map frame's position and the polar phase-correlation heading (no metric pose);
- ``pose``: metric pose from the BEV for the top-1 candidate (no re-ranking);
- ``pose_rerank``: metric pose for the top-k, re-ranked by the BEV correlation peak (the default);
- ``pose_rerank_fused``: position = peak-weighted mean of the candidates near the chosen one
  (``pose.fuse_radius_m``; radius and weight chosen on val);
- ``pose_rerank_fused_hmm``: as above with the HMM sequence filter (``sequence=hmm``; its settings
  chosen on val).

Confidence: fitted on val (success = within 2 m and 5 deg), precision-recall on test. Timings: CPU time
per query and stage on one thread, descriptor and pose measured interleaved in this process. Counts
come with Wilson 95% intervals; re-ranking vs top-1 R@1 with an exact McNemar test on the same queries.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from bevpr.evaluation.localization import errors, share_at_precision, success
from bevpr.evaluation.statistics import mcnemar_exact, wilson_interval
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.inference import Localizer
from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.calibration import fit_translation_gain
from bevpr.inference.confidence import ConfidenceModel
from bevpr.inference.map import LocalizationMap
from bevpr.inference.sequence import SequenceConfig, apply_choice, filter_sequence
from bevpr.models.yaw import estimate_yaw


def embed_session(loc: Localizer, root, session, region, batch_size=16):
    ds = loc.dataset(root, session, region)
    desc, bev, cpu = [], [], 0.0
    for batch in loc._loader(ds, batch_size, 0):
        t = time.process_time()
        out = loc.embed(batch, want_bev=True)
        cpu += time.process_time() - t
        desc.append(out["descriptor"].cpu())
        bev.append(out["bev"].to(torch.float16).cpu())
    return ds, torch.cat(desc), torch.cat(bev), cpu / len(ds)


def count(ok: np.ndarray) -> dict:
    k, n = int(ok.sum()), int(len(ok))
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "share": k / max(n, 1), "ci95": [lo, hi]}


def evaluate(loc, ds, desc, bev, top_k, variant, seq_cfg):
    """Results of one variant; returns (results, cpu seconds per query of retrieval + pose)."""
    loc.pose = None if variant == "retrieval" else loc._pose_cfg
    loc.rerank = variant.startswith("pose_rerank")
    results, cpu = [], 0.0
    for s in range(0, len(desc), 16):
        d, b = desc[s : s + 16], bev[s : s + 16].float()
        t = time.process_time()
        res = loc.localize_embedded(d, None, top_k, bev=b if loc.pose is not None else None)
        cpu += time.process_time() - t
        results += res
    if variant == "retrieval":  # polar heading of the top-1 (the model's own polar BEVs, full channels)
        q = cartesian_to_polar(bev.float(), loc.model.num_rings, loc.model.num_sectors)
        top1 = np.array([r.db_indices[0] for r in results])
        ref = cartesian_to_polar(loc._full_map_bev[top1].float(), loc.model.num_rings, loc.model.num_sectors)
        rel = estimate_yaw(q, ref).numpy().astype(np.float64)
        for r, y in zip(results, rel):
            r.relative_yaw, r.heading = float(y), float(math.remainder(r.db_yaw + y, 2 * math.pi))
    return results, cpu / len(desc)


def post_process(results, ds, m, seq_cfg=None, fuse=None):
    """A copy of pose results with the HMM choice and / or candidate fusion applied."""
    res = copy.deepcopy(results)
    choice = np.array([r.map_rank for r in res])
    if seq_cfg is not None:
        sess = ds.split.sessions[0]
        choice = filter_sequence(res, sess.timestamps_us[ds.split.frame], seq_cfg)
    apply_choice(res, choice, m.yaws, fuse)
    return res


def tune(val_results, val_ds, m, grid, make):
    """The setting of ``grid`` with the most val queries within 2 m and 5 deg (ties: the first)."""
    best, best_k = None, -1
    for g in grid:
        res = post_process(val_results, val_ds, m, **make(g))
        pe, he = errors(res, val_ds.split.xy, val_ds.split.yaw)
        k = int(success(pe, he).sum())
        med = np.median(pe[pe <= 2.0]) if (pe <= 2.0).any() else np.inf
        score = (k, -med)
        if best is None or score > best_k:
            best, best_k = g, score
    return best


def summarize_variant(results, ds, m, radius=2.0, max_head=5.0):
    pe, he = errors(results, ds.split.xy, ds.split.yaw)
    chosen = np.array([r.db_indices[r.map_rank] for r in results])
    retrieved_ok = np.linalg.norm(m.positions[chosen] - ds.split.xy, axis=1) <= radius
    top1 = np.array([r.db_indices[0] for r in results])
    has_match = np.linalg.norm(ds.split.xy[:, None] - m.positions[None], axis=2).min(1) <= radius
    ok = success(pe, he, radius, max_head)
    med = lambda a: float(np.median(a)) if len(a) else float("nan")  # noqa: E731
    return {
        "queries": len(results),
        "queries_with_a_map_place_within_2m": int(has_match.sum()),
        "R@1_chosen_frame_within_2m": count(retrieved_ok[has_match]),
        "R@1_descriptor_top1_within_2m": count(
            (np.linalg.norm(m.positions[top1] - ds.split.xy, axis=1) <= radius)[has_match]
        ),
        "correct_retrieval": {
            "median_position_error_m": med(pe[retrieved_ok]),
            "median_heading_error_deg": med(he[retrieved_ok]),
            "p75_position_error_m": float(np.percentile(pe[retrieved_ok], 75)) if retrieved_ok.any() else float("nan"),
        },
        "all": {"median_position_error_m": med(pe), "median_heading_error_deg": med(he)},
        "within_2m_5deg": count(ok),
        "_ok": ok,
        "_retrieved_ok": retrieved_ok & has_match,
    }


def render_markdown(out: dict) -> str:
    """The results table (test region of the query session; settings chosen on val)."""

    def pct(c):
        return f"{100 * c['share']:.1f}% ({c['k']}/{c['n']}, 95% CI {100 * c['ci95'][0]:.1f}-{100 * c['ci95'][1]:.1f})"

    t = out["timings_cpu_ms_per_query"]
    lines = [
        "# Localization results",
        "",
        f"Command: `{out['command']}` (commit {out['commit']}). Checkpoint `{out['checkpoint']}` (epoch "
        f"{out['checkpoint_epoch']}, sha1 {out['checkpoint_sha1']}); world `{out['world']}`. Map: every frame of "
        f"`{out['map']['session']}` ({out['map']['frames']} frames, BEVs {out['map']['bev_dims']} PCA channels = "
        f"{out['map']['bev_kb_per_place']:.0f} KB a place, {100 * out['map']['bev_explained_variance']:.1f}% of the "
        "variance). Queries: the `query` session's test region; every setting chosen on its val region. "
        f"Load average at the start {out['load_average_start'][0]:.1f} (2 shared cores), {out['threads']} torch thread(s).",
        "",
        "| variant (test) | R@1 (2 m) | median position error, correct retrievals | median heading error, correct | within 2 m and 5 deg | share at 90 / 95 / 99% precision |",
        "|---|---|---|---|---|---|",
    ]
    for v, d in out["variants"].items():
        x = d["test"]
        c = x["correct_retrieval"]
        sp = x.get("confidence", {}).get("share_within_2m_5deg_at_precision")
        spt = " / ".join(f"{100 * sp[k]['share']:.1f}%" for k in ("0.9", "0.95", "0.99")) if sp else "-"
        lines.append(
            f"| {v} | {pct(x['R@1_chosen_frame_within_2m'])} | {c['median_position_error_m']:.3f} m | "
            f"{c['median_heading_error_deg']:.2f} deg | {pct(x['within_2m_5deg'])} | {spt} |"
        )
    lines += [
        "",
        f"Descriptor R@1 of the top-1 (no re-ranking): {pct(out['variants']['pose']['test']['R@1_descriptor_top1_within_2m'])}.",
        "",
        f"CPU time per query (one thread, measured interleaved in one process): descriptor {t['descriptor']:.1f} ms, "
        f"retrieval {t['retrieval']:.3f} ms, pose (top-{out.get('top_k', 5)}) {t['pose']:.2f} ms = "
        f"{100 * t['pose_share_of_descriptor']:.1f}% of the descriptor time.",
        "",
        "Paired tests on the same test queries (exact McNemar): "
        + "; ".join(
            f"{k}: {v['a_only']} vs {v['b_only']} queries, p = {v['p']:.2g}"
            for k, v in out["paired_tests_test"].items()
        ),
        "",
        f"Settings chosen on val: `{json.dumps(out['tuned_on_val'])}`.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--root", required=True, help="dataset root (the checkpoint's world)")
    ap.add_argument("--map-session", default="db")
    ap.add_argument("--query-session", default="query")
    ap.add_argument("--top-k", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="experiments/localization_results.json")
    ap.add_argument("--render-only", action="store_true", help="rewrite the .md from an existing --out json")
    a = ap.parse_args(argv)
    if a.render_only:
        Path(a.out).with_suffix(".md").write_text(render_markdown(json.loads(Path(a.out).read_text())))
        return
    torch.set_num_threads(a.threads)
    torch.set_grad_enabled(False)
    loc = Localizer.from_checkpoint(a.checkpoint)
    ck_bytes = Path(loc.checkpoint_path).read_bytes()
    ck_meta = {
        "checkpoint_epoch": int(
            torch.load(io.BytesIO(ck_bytes), map_location="cpu", weights_only=False).get("epoch", -1)
        ),
        "checkpoint_sha1": hashlib.sha1(ck_bytes).hexdigest()[:16],
    }
    del ck_bytes
    loc._pose_cfg = loc.pose
    t0 = time.time()
    mds, mdesc, mbev, map_cpu = embed_session(loc, a.root, a.map_session, None)
    proj = BEVProjection.fit(mbev[:128].float(), 8)  # as the map builder: fitted on the first 128 frames
    sess = mds.split.sessions[0]
    loc.map = LocalizationMap(
        descriptors=mdesc.numpy(),
        positions=mds.split.xy.copy(),
        yaws=mds.split.yaw.copy(),
        frame_ids=np.array([sess.frames[i].frame_id for i in mds.split.frame], np.int64),
        frames=mds.split.frame.copy(),
        session=a.map_session,
        region=None,
        dataset_root=str(a.root),
        fingerprint=loc.fingerprint(),
        bev=proj.project(mbev.float()).to(torch.float16).numpy(),
        bev_projection=proj,
    )
    loc._full_map_bev = mbev
    queries = {r: embed_session(loc, a.root, a.query_session, r) for r in ("val", "test")}
    seq_cfg = SequenceConfig()
    out = {
        "command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip(),
        "checkpoint": loc.checkpoint_path,
        **ck_meta,
        "world": str(a.root),
        "map": {
            "session": a.map_session,
            "region": "all",
            "frames": len(loc.map),
            "bev_dims": proj.dims,
            "bev_explained_variance": proj.explained,
            "bev_kb_per_place": loc.map.bev[0].nbytes / 1024,
        },
        "pose_config": vars(loc._pose_cfg),
        "threads": a.threads,
        "load_average_start": os.getloadavg(),
        "variants": {},
    }
    per = {}
    for region in ("val", "test"):
        ds, desc, bev, desc_cpu = queries[region]
        for v in ("retrieval", "pose", "pose_rerank"):
            res, cpu = evaluate(loc, ds, desc, bev, a.top_k, v, seq_cfg)
            s = summarize_variant(res, ds, loc.map)
            s["cpu_ms_per_query"] = {"descriptor": 1e3 * desc_cpu, "retrieval_and_pose": 1e3 * cpu}
            per[(region, v)] = (res, ds, s)
    # fusion and HMM settings: chosen on val only, then applied to both regions
    # translation gain: least squares on val's correctly retrieved queries (the map frame's axes)
    vres, vds = per[("val", "pose_rerank")][:2]
    gain = fit_translation_gain(vres, vds.split.xy, loc.map.positions, loc.map.yaws)
    base = loc._pose_cfg
    loc._pose_cfg = dataclasses.replace(base, translation_gain=gain)
    for region in ("val", "test"):
        ds, desc, bev, desc_cpu = queries[region]
        res, cpu = evaluate(loc, ds, desc, bev, a.top_k, "pose_rerank", seq_cfg)
        per[(region, "pose_rerank_gain")] = (res, ds, summarize_variant(res, ds, loc.map))
    loc._pose_cfg = base
    fuse_grid = [(0.0, 0.0)] + [(r, b) for r in (1.5, 3.0) for b in (20.0, 50.0, 100.0)]
    hmm_grid = [
        SequenceConfig(window=w, motion_sigma_m=sg, peak_weight=pw)
        for w in (3, 5)
        for sg in (2.0, 5.0)
        for pw in (10.0, 30.0, 100.0)
    ]
    tuned = {"translation_gain": gain}
    for base_v in ("pose_rerank", "pose_rerank_gain"):
        vres, vds = per[("val", base_v)][:2]
        fuse = tune(vres, vds, loc.map, fuse_grid, lambda g: {"fuse": g})
        seq = tune(vres, vds, loc.map, hmm_grid, lambda g, f=fuse: {"seq_cfg": g, "fuse": f})
        tuned[base_v] = {"fuse_radius_m_beta": fuse, "sequence": vars(seq)}
        for region in ("val", "test"):
            res, ds, _ = per[(region, base_v)]
            for v, kw in ((f"{base_v}_fused", {"fuse": fuse}), (f"{base_v}_fused_hmm", {"fuse": fuse, "seq_cfg": seq})):
                r2 = post_process(res, ds, loc.map, **kw)
                per[(region, v)] = (r2, ds, summarize_variant(r2, ds, loc.map))
    out["tuned_on_val"] = tuned
    # timings: retrieval alone vs retrieval + pose, interleaved, on the test queries
    ds, desc, bev, desc_cpu = queries["test"]
    tr = [evaluate(loc, ds, desc, bev, a.top_k, "retrieval", seq_cfg)[1] for _ in range(2)]
    tp = [evaluate(loc, ds, desc, bev, a.top_k, "pose_rerank", seq_cfg)[1] for _ in range(2)]
    retrieval_cpu = min(tr)
    pose_cpu = min(tp)
    out["timings_cpu_ms_per_query"] = {
        "descriptor": 1e3 * desc_cpu,
        "map_descriptor": 1e3 * map_cpu,
        "retrieval_plus_pose_top_k": 1e3 * pose_cpu,
        "retrieval": 1e3 * retrieval_cpu,
        "pose": 1e3 * (pose_cpu - retrieval_cpu),
        "pose_share_of_descriptor": (pose_cpu - retrieval_cpu) / desc_cpu,
    }
    variants = (
        "retrieval",
        "pose",
        "pose_rerank",
        "pose_rerank_fused",
        "pose_rerank_fused_hmm",
        "pose_rerank_gain",
        "pose_rerank_gain_fused",
        "pose_rerank_gain_fused_hmm",
    )
    for v in variants:
        val_res, _, _ = per[("val", v)]
        res, ds, s = per[("test", v)]
        if v != "retrieval":
            _, val_ds, val_s = per[("val", v)]
            cm = ConfidenceModel.fit(val_res, val_s["_ok"])
            conf = cm.predict(res)
            s["confidence"] = {
                "fitted_on": f"{a.query_session}:val ({cm.meta['calibration_successes']}/{cm.meta['calibration_queries']} successes)",
                "weights": dict(zip(cm.names, cm.weights.round(3).tolist())),
                "share_within_2m_5deg_at_precision": share_at_precision(conf, s["_ok"]),
            }
        out["variants"][v] = {
            "test": {k: val for k, val in s.items() if not k.startswith("_")},
            "val": {k: val for k, val in per[("val", v)][2].items() if not k.startswith("_")},
        }
    a_ok = per[("test", "pose")][2]["_retrieved_ok"]
    b_ok = per[("test", "pose_rerank")][2]["_retrieved_ok"]
    c_ok = per[("test", "pose_rerank_fused_hmm")][2]["_retrieved_ok"]
    out["paired_tests_test"] = {
        "rerank_vs_top1_R@1": mcnemar_exact(b_ok, a_ok),
        "hmm_vs_rerank_R@1": mcnemar_exact(c_ok, b_ok),
        "hmm_vs_no_hmm_within_2m_5deg": mcnemar_exact(
            per[("test", "pose_rerank_fused_hmm")][2]["_ok"], per[("test", "pose_rerank_fused")][2]["_ok"]
        ),
        "fused_vs_rerank_within_2m_5deg": mcnemar_exact(
            per[("test", "pose_rerank_fused")][2]["_ok"], per[("test", "pose_rerank")][2]["_ok"]
        ),
    }
    out["load_average_end"] = os.getloadavg()
    out["wall_s"] = time.time() - t0
    out["top_k"] = a.top_k
    Path(a.out).write_text(json.dumps(out, indent=1, default=float))
    Path(a.out).with_suffix(".md").write_text(render_markdown(json.loads(Path(a.out).read_text())))
    print(json.dumps({k: out[k] for k in ("timings_cpu_ms_per_query", "paired_tests_test")}, indent=1, default=float))
    for v, d in out["variants"].items():
        t = d["test"]
        print(
            v,
            "R@1",
            t["R@1_chosen_frame_within_2m"]["share"],
            "correct:",
            t["correct_retrieval"],
            "2m5deg",
            t["within_2m_5deg"]["share"],
            t.get("confidence", {}).get("share_within_2m_5deg_at_precision"),
        )


if __name__ == "__main__":
    main()
