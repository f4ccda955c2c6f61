"""Paired comparison of two localization results on the same queries: two settings of one checkpoint (the
pose BEV's grid ``pose.bev_grid_size``, its channels ``--bev-dims``, any other setting of
:mod:`localization_results`), or two checkpoints (e.g. a model trained on a finer grid against one trained on
the default grid).

    python experiments/localization_pose_grid.py \
        --a experiments/results/localization_vanilla_sync50_seed0_grid64.json \
        --b experiments/results/localization_vanilla_sync50_seed0_grid32.json \
        --out experiments/results/localization_pose_grid.json

Each side is a :mod:`localization_results` json: its checkpoint, its settings chosen on val and its
embedding cache. The chosen default (``pose_rerank_fused``) is recomputed on the ``query`` test region
from the cache (no re-embedding) and the two are compared on the same queries:

- position and heading errors over the queries both sides retrieve correctly: each side's median, the
  difference of medians A - B with a 95% place-block bootstrap interval (10 m map cells, 2000
  resamples) and the exact Wilcoxon signed-rank test of the per-query differences (scipy);
- localized within 2 m and 5 deg: exact McNemar test (A only vs B only).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from localization_embed import DEFAULT_CACHE, cache_for, checkpoint_sha1, load_or_embed
from localization_results import localize, make_map, post_process
from scipy.stats import wilcoxon

from bevpr.data.files import atomic_write_text
from bevpr.evaluation.localization import errors, success
from bevpr.evaluation.statistics import mcnemar_exact, place_blocks
from bevpr.inference import Localizer
from bevpr.inference.pose import PoseConfig


def side(path: Path, cache: Path) -> dict:
    """Per-query test errors of the chosen default of one results json."""
    r = json.loads(path.read_text())
    kw = dict(r["tuned_on_val"]["pose"])
    kw["translation_gain"] = tuple(kw["translation_gain"])
    pose = PoseConfig(**kw)
    loc = Localizer.from_checkpoint(r["checkpoint"], pose=pose)
    sha = checkpoint_sha1(loc.checkpoint_path)
    c = cache_for(cache, pose.bev_grid_size, pose.bev_source)
    m = make_map(loc, load_or_embed(loc, sha, "db", "test", c), r["map"]["bev_dims"])
    q = load_or_embed(loc, sha, "query", "test", c)
    res = localize(loc, m, q, r["top_k"], dataclasses.replace(pose, fuse_radius_m=0.0), True)
    res = post_process(res, q, m, fuse=(pose.fuse_radius_m, pose.fuse_beta))
    xy = q["xy"].numpy()
    pe, he = errors(res, xy, q["yaw"].numpy())
    chosen = np.array([x.db_indices[x.map_rank] for x in res])
    retrieved = np.linalg.norm(m.positions[chosen] - xy, axis=1) <= 2.0
    return {
        "json": str(path),
        "grid": int(m.bev.shape[-1]),
        "bev_dims": int(r["map"]["bev_dims"]),
        "source": r["map"].get("bev_source", "image"),
        "checkpoint": r["checkpoint"],
        "sha": sha,
        "pe": pe,
        "he": he,
        "retrieved": retrieved,
        "ok": success(pe, he, 2.0, 5.0),
        "xy": xy,
        "timings": r["timings_cpu_ms_per_query"],
        "kb": r["map"]["bev_kb_per_place"],
    }


def median_diff_interval(a, b, blocks, n_boot=2000, seed=0) -> list[float]:
    """95% place-block bootstrap interval of median(a) - median(b) (paired: blocks resampled together)."""
    rng = np.random.default_rng(seed)
    ids = np.unique(blocks)
    members = [np.flatnonzero(blocks == i) for i in ids]
    diffs = np.empty(n_boot)
    for t in range(n_boot):  # 2000 resamples of ~70 blocks: not a hot path
        idx = np.concatenate([members[i] for i in rng.integers(0, len(ids), len(ids))])
        diffs[t] = np.median(a[idx]) - np.median(b[idx])
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return [float(lo), float(hi)]


def compare(A: dict, B: dict) -> dict:
    if A["xy"].shape != B["xy"].shape or not np.allclose(A["xy"], B["xy"]):
        raise SystemExit(
            f"localization_pose_grid: {A['json']} and {B['json']} are not of the same queries "
            f"({len(A['xy'])} vs {len(B['xy'])} query positions, or positions differ): nothing to pair"
        )
    both = A["retrieved"] & B["retrieved"]
    blocks = place_blocks(A["xy"][both])
    out = {"queries": int(len(both)), "both_retrieved": int(both.sum())}
    for key, unit in (("pe", "m"), ("he", "deg")):
        a, b = A[key][both], B[key][both]
        out[{"pe": "position_error", "he": "heading_error"}[key]] = {
            "unit": unit,
            "median_a": float(np.median(a)),
            "median_b": float(np.median(b)),
            "median_a_minus_b": float(np.median(a) - np.median(b)),
            "ci95_block_bootstrap": median_diff_interval(a, b, blocks),
            "a_smaller_share": float(np.mean(a < b)),
            "wilcoxon_p": float(wilcoxon(a, b).pvalue),
        }
    out["within_2m_5deg"] = {"a": int(A["ok"].sum()), "b": int(B["ok"].sum()), **mcnemar_exact(A["ok"], B["ok"])}
    out["retrieved_R@1"] = {
        "a": int(A["retrieved"].sum()),
        "b": int(B["retrieved"].sum()),
        **mcnemar_exact(A["retrieved"], B["retrieved"]),
    }
    return out


def _side_text(x: dict, own_checkpoint: bool) -> str:
    what = "LiDAR-raster pose BEV (`pose.bev_source=lidar`)" if x.get("source") == "lidar" else "pose BEV"
    text = f"{what} {x['grid']} x {x['grid']} cells, {x['bev_dims']} PCA channels a map place ({x['kb']:.0f} KB)"
    return text + (f", checkpoint `{x['checkpoint']}` (sha1 {x['sha']})" if own_checkpoint else "")


def _grid_text(a: dict, b: dict) -> str:
    """How an image pose BEV on another grid than the model's is made (said only where one side has one)."""
    if "image" not in (a.get("source", "image"), b.get("source", "image")):
        return ""
    return "An image pose BEV on a grid other than the model's is `pose.bev_grid_size`, rendered by the encoder with its trained weights. "


def render(out: dict) -> str:
    a, b = out["a"], out["b"]
    c = out["comparison"]
    same = a["sha"] == b["sha"]
    models = (
        f"Checkpoint `{a['checkpoint']}` (sha1 {a['sha']}) on both sides"
        if same
        else "Two checkpoints (below), compared on the same queries"
    )
    rows = []
    for k in ("position_error", "heading_error"):
        v = c[k]
        u = v["unit"]
        rows.append(
            f"| median {k.replace('_', ' ')} ({c['both_retrieved']} queries both retrieve) | {v['median_a']:.3f} {u} | "
            f"{v['median_b']:.3f} {u} | {v['median_a_minus_b']:+.3f} [{v['ci95_block_bootstrap'][0]:+.3f}, "
            f"{v['ci95_block_bootstrap'][1]:+.3f}] {u} | Wilcoxon p = {v['wilcoxon_p']:.2g}; A smaller on "
            f"{100 * v['a_smaller_share']:.0f}% |"
        )
    w, r = c["within_2m_5deg"], c["retrieved_R@1"]
    rows.append(
        f"| within 2 m and 5 deg | {w['a']}/{c['queries']} | {w['b']}/{c['queries']} | {w['a'] - w['b']:+d} | "
        f"McNemar {w['a_only']} vs {w['b_only']}, p = {w['p']:.2g} |"
    )
    rows.append(
        f"| chosen frame within 2 m (R@1 after re-ranking) | {r['a']}/{c['queries']} | {r['b']}/{c['queries']} | "
        f"{r['a'] - r['b']:+d} | McNemar {r['a_only']} vs {r['b_only']}, p = {r['p']:.2g} |"
    )
    ta, tb = a["timings"], b["timings"]
    rows.append(
        f"| CPU ms per query, one thread: descriptor / pose (top-5) | {ta['descriptor']:.1f} / {ta['pose']:.1f} "
        f"({100 * ta['pose_share_of_descriptor']:.0f}%) | {tb['descriptor']:.1f} / {tb['pose']:.1f} "
        f"({100 * tb['pose_share_of_descriptor']:.0f}%) | | measured in each results run |"
    )
    rows.append(f"| map BEV per place | {a['kb']:.0f} KB | {b['kb']:.0f} KB | | float16 |")
    return "\n".join(
        [
            "# Metric pose: paired comparison of two settings",
            "",
            f"Generated by `{out['command']}` (commit {out['commit']}). {models}; `query` session, test region "
            f"({c['queries']} queries), the chosen default of each side (`pose_rerank_fused`, settings chosen on val "
            f"by `experiments/localization_results.py`). A: {_side_text(a, not same)}; B: {_side_text(b, not same)}. "
            f"{_grid_text(a, b)}Intervals: 95% "
            "place-block bootstrap (10 m cells) of the difference of medians; the Wilcoxon test treats queries as "
            "independent (queries about 1 m apart are not), so its p is optimistic: the interval is the measure.",
            "",
            "| measure | A | B | A - B [95%] | test |",
            "|---|---|---|---|---|",
            *rows,
            "",
        ]
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, type=Path)
    ap.add_argument("--b", required=True, type=Path)
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--out", default="experiments/results/localization_pose_grid.json", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    A, B = side(a.a, Path(a.cache)), side(a.b, Path(a.cache))
    keep = ("json", "grid", "bev_dims", "source", "checkpoint", "sha", "timings", "kb")
    out = {
        "command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip(),
        "sha": A["sha"] if A["sha"] == B["sha"] else None,
        "a": {k: A[k] for k in keep},
        "b": {k: B[k] for k in keep},
        "comparison": compare(A, B),
    }
    atomic_write_text(a.out, json.dumps(out, indent=1))
    atomic_write_text(a.out.with_suffix(".md"), render(out))
    print(render(out))


if __name__ == "__main__":
    main()
