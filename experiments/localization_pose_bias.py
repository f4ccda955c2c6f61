"""Bias of the BEV translation estimate: regression of estimated on true relative translation.

    python experiments/localization_pose_bias.py --checkpoint /work/runs/final/default/seed0/checkpoints/best.ckpt

Pairs (embeddings from the cache of :mod:`localization_embed`, map BEVs projected as in
:mod:`localization_results`): each ``query`` frame against its ground-truth nearest ``db`` frame, and
consecutive ``db`` frames (i against i + 1 and i + 2). Per pair the true ``T_c_q`` translation (metres,
the map frame's body axes: x forward, y left) against :func:`bevpr.inference.pose.estimate_relative_pose`
with the default :class:`~bevpr.inference.pose.PoseConfig`. Reported per axis: the slope and intercept of
estimate on truth (shrinkage and offset), the cross-axis slopes (an axis swap or sign error would show
here), the least-squares gain of truth on estimate (what a calibrated gain would apply: below the
inverse shrinkage when the estimate is noisy, regression dilution), the median ratio of the estimate
projected on the true offset to its length, the median signed error, and the error by true offset
magnitude. Slopes and gains also without the pairs off by 1.5 m or more (wrong peaks). Variants remove a share ``alpha`` of the image-independent part of the BEV (the per-cell
mean of the map's first 128 projected BEVs, the pattern the rig leaves at zero shift). Settings are
never chosen here; the test region is measured for the offset distribution only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch
from localization_embed import DEFAULT_CACHE, checkpoint_sha1, load_or_embed
from localization_results import make_map

from bevpr.data.files import atomic_write_text
from bevpr.inference import Localizer
from bevpr.inference.pose import PoseConfig, estimate_relative_pose

BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 5.0))


def local(p: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Points p (P, 2) map metres in the body axes of frames at (xy (P, 2), yaw (P,))."""
    d, c, s = p - xy, np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)


def regress(est: np.ndarray, tru: np.ndarray) -> dict:
    """Per-axis statistics of estimated vs true translations (P, 2) metres (see the module docstring)."""
    err = est - tru
    A = np.c_[tru, np.ones(len(tru))]
    coef = np.linalg.lstsq(A, est, rcond=None)[0]  # (3, 2): est_axis = a x + b y + c
    mag, ne = np.linalg.norm(tru, axis=1), np.linalg.norm(err, axis=1)
    inl = ne < 1.5  # without the gross failures (a wrong peak), which dominate least squares
    coef_in = np.linalg.lstsq(A[inl], est[inl], rcond=None)[0]
    gain = (est[inl] * tru[inl]).sum(0) / np.maximum((est[inl] ** 2).sum(0), 1e-12)
    along = (est * tru).sum(1) / np.maximum(mag**2, 1e-12)  # estimate projected on the true direction
    bins = []
    for lo, hi in BINS:
        s = (mag >= lo) & (mag < hi)
        if s.sum() >= 3:
            bins.append({"true_m": [lo, hi], "n": int(s.sum()), "median_error_m": float(np.median(ne[s]))})
    return {
        "pairs": len(tru),
        "median_error_m": float(np.median(ne)),
        "error_percentiles_25_50_75_90_95_m": np.percentile(ne, [25, 50, 75, 90, 95]).round(4).tolist(),
        "median_signed_error_m": np.median(err, 0).round(4).tolist(),
        "slope_est_on_true": [float(coef[0, 0]), float(coef[1, 1])],
        "cross_slopes_x_on_y_y_on_x": [float(coef[1, 0]), float(coef[0, 1])],
        "intercept_m": coef[2].round(4).tolist(),
        "inliers_error_below_1.5m": int(inl.sum()),
        "slope_est_on_true_inliers": [float(coef_in[0, 0]), float(coef_in[1, 1])],
        "corr": [float(np.corrcoef(est[:, a], tru[:, a])[0, 1]) for a in (0, 1)],
        "lsq_gain_true_on_est_inliers": gain.round(4).tolist(),
        "median_ratio_along_true_offset_above_0.25m": float(np.median(along[mag > 0.25])),
        "true_std_m": tru.std(0).round(4).tolist(),
        "by_true_offset": bins,
    }


def pipeline_val(loc: Localizer, db: dict, q: dict, dims: int, top_k: int = 5) -> dict:
    """Median position error of correct retrievals (re-ranked, fused as the default) on val for
    alternatives to the default estimator: a translation gain, removing the image-independent pattern,
    equalizing the PCA channels, more channels. The default is the val optimum if none is lower."""
    from localization_results import localize, post_process, summarize

    def run(m, cfg: PoseConfig | None = None):
        cfg = cfg or PoseConfig()
        nofuse = dataclasses.replace(cfg, fuse_radius_m=0.0)
        res = post_process(localize(loc, m, q, top_k, nofuse, True), q, m, fuse=(cfg.fuse_radius_m, cfg.fuse_beta))
        s = summarize(res, q, m)
        c = s["correct_retrieval"]
        return {
            "correct_retrievals": c["n"],
            "within_2m_5deg": s["within_2m_5deg"]["k"],
            "median_position_error_m": c["median_position_error_m"],
            "median_heading_error_deg": c["median_heading_error_deg"],
        }

    out = {"default": run(make_map(loc, db, dims))}
    for g in ((1.0, 1.1), (1.0, 1.25), (1.1, 1.1), (1.0, 1.5), (0.9, 1.0)):
        out[f"translation_gain_{g[0]}_{g[1]}"] = run(make_map(loc, db, dims), PoseConfig(translation_gain=g))
    for alpha in (0.5, 1.0):  # pattern removed from the map's and the query's BEVs alike
        m = make_map(loc, db, dims)
        base = m.bev_projection.project
        pattern = torch.from_numpy(m.bev[:128]).float().mean(0)
        m.bev = (torch.from_numpy(m.bev).float() - alpha * pattern).to(torch.float16).numpy()
        m.bev_projection.project = lambda b, base=base, p=alpha * pattern: base(b) - p
        out[f"minus_{alpha}_pattern"] = run(m)
    for gamma in (0.5, 1.0):  # PCA channel c scaled by (std_c / std_0) ** -gamma (1: unit variance)
        m = make_map(loc, db, dims)
        sd = torch.from_numpy(m.bev[:128]).float().std(dim=(0, 2, 3))
        m.bev_projection.basis = (m.bev_projection.basis * ((sd / sd[0]) ** -gamma).numpy()[None]).astype(np.float32)
        m.bev = m.bev_projection.project(db["bev"].float()).to(torch.float16).numpy()
        out[f"equalized_channels_gamma_{gamma}"] = run(m)
    out["bev_dims_16"] = run(make_map(loc, db, 16))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--bev-dims", type=int, default=8)
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--out", default="experiments/localization_pose_bias.json")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    loc = Localizer.from_checkpoint(a.checkpoint)
    sha = checkpoint_sha1(loc.checkpoint_path)
    out = {"command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])}
    out["checkpoint"], out["pose"] = loc.checkpoint_path, vars(PoseConfig())
    for region in ("val", "test"):
        db = load_or_embed(loc, sha, "db", region, Path(a.cache))
        q = load_or_embed(loc, sha, "query", region, Path(a.cache))
        m = make_map(loc, db, a.bev_dims)
        mxy, myaw, qxy = db["xy"].numpy(), db["yaw"].numpy(), q["xy"].numpy()
        nn = np.linalg.norm(qxy[:, None] - mxy[None], axis=2).argmin(1)
        Pd, Pq = torch.from_numpy(m.bev).float(), m.bev_projection.project(q["bev"].float())
        pattern = Pd[:128].mean(0, keepdim=True)
        tru = local(qxy, mxy[nn], myaw[nn])
        r = {
            "queries": len(qxy),
            "nearest_db_frame_distance_percentiles_25_50_75_90_m": np.percentile(
                np.linalg.norm(tru, axis=1), [25, 50, 75, 90]
            )
            .round(3)
            .tolist(),
            "pattern_energy_share": float((pattern**2).sum() / (Pd[:128] ** 2).mean(0).sum()),
        }
        est = lambda Q, C: estimate_relative_pose(Q, C, loc.bev_range, loc.num_sectors).translation  # noqa: E731
        r["query_vs_nearest_db"] = regress(est(Pq, Pd[nn]), tru)
        if region == "val":
            for alpha in (0.25, 0.5, 1.0):
                r[f"query_vs_nearest_db_minus_{alpha}_pattern"] = regress(
                    est(Pq - alpha * pattern, Pd[nn] - alpha * pattern), tru
                )
            for step in (1, 2):
                i = np.arange(len(mxy) - step)
                i = i[np.linalg.norm(mxy[i] - mxy[i + step], axis=1) < 3.0 * step]
                r[f"db_i_vs_i_plus_{step}"] = regress(
                    est(Pd[i], Pd[i + step]), local(mxy[i], mxy[i + step], myaw[i + step])
                )
            r["pipeline_alternatives"] = pipeline_val(loc, db, q, a.bev_dims)
        out[region] = r
        print(region, json.dumps(r["query_vs_nearest_db"]), flush=True)
    p = Path(a.out)
    atomic_write_text(p, json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
