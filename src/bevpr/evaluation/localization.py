"""Localization metrics: position / heading errors of estimated poses against ground truth."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from bevpr.geometry.transforms import wrap_angle


def errors(results: Sequence, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (M,) metres and heading errors (M,) degrees in [0, 180] of localization results
    (objects with ``position`` (x, y) and ``heading`` radians or None) against ground truth ``xy``
    (M, 2) metres and ``yaw`` (M,) radians (NaN without a heading or a ground-truth pose)."""
    est = np.array([r.position for r in results], np.float64).reshape(-1, 2)
    pos_err = np.linalg.norm(est - np.asarray(xy, np.float64).reshape(-1, 2), axis=1)
    head = np.array([np.nan if r.heading is None else r.heading for r in results], np.float64)
    head_err = np.abs(np.degrees(wrap_angle(head - np.asarray(yaw, np.float64))))
    return pos_err, head_err


def summarize(pos_err: np.ndarray, head_err: np.ndarray, radius: float = 2.0) -> dict:
    """Median position / heading errors, share within ``radius``; headings also over the queries within it."""
    ok = np.isfinite(pos_err)
    within = ok & (pos_err <= radius)
    med = lambda a: float(np.median(a)) if len(a) else math.nan  # noqa: E731
    h = head_err[np.isfinite(head_err)]
    hw = head_err[within & np.isfinite(head_err)]
    return {
        "queries": int(len(pos_err)),
        "with_ground_truth": int(ok.sum()),
        "median_position_error_m": med(pos_err[ok]),
        f"share_within_{radius:g}m": float(within.sum() / max(int(ok.sum()), 1)),
        "median_heading_error_deg": med(h),
        f"median_heading_error_deg_within_{radius:g}m": med(hw),
        "radius_m": float(radius),
    }


def success(pos_err: np.ndarray, head_err: np.ndarray, radius: float = 2.0, max_heading_deg: float = 5.0) -> np.ndarray:
    """(M,) bool: localized within ``radius`` metres and (where a heading exists) ``max_heading_deg``."""
    ok_head = np.where(np.isnan(head_err), True, head_err <= max_heading_deg)
    return np.isfinite(pos_err) & (pos_err <= radius) & ok_head


def precision_recall(confidence: np.ndarray, correct: np.ndarray) -> dict[str, np.ndarray]:
    """Precision / recall when accepting the queries at or above each confidence threshold.

    Returns ``threshold`` (T,) descending distinct confidences, ``precision`` (T,) correct share of
    the accepted, ``recall`` (T,) correct accepted over *all* queries (the share localized), ``accepted``.
    """
    conf = np.asarray(confidence, np.float64)
    ok = np.asarray(correct, bool)
    order = np.argsort(-conf, kind="stable")
    c, o = conf[order], ok[order]
    tp = np.cumsum(o)
    n = np.arange(1, len(c) + 1)
    last = np.r_[c[1:] != c[:-1], True]  # thresholds between distinct confidences
    return {
        "threshold": c[last],
        "precision": tp[last] / n[last],
        "recall": tp[last] / max(len(c), 1),
        "accepted": n[last],
    }


def share_at_precision(confidence: np.ndarray, correct: np.ndarray, levels=(0.9, 0.95, 0.99)) -> dict[str, dict]:
    """For each precision level, the largest share of all queries localized correctly among the accepted
    at a threshold whose precision is at least that level (0 when no threshold reaches it)."""
    pr = precision_recall(confidence, correct)
    out = {}
    for lv in levels:
        ok = pr["precision"] >= lv
        if ok.any():
            i = int(np.argmax(np.where(ok, pr["recall"], -1.0)))
            out[f"{lv:g}"] = {
                "share": float(pr["recall"][i]),
                "threshold": float(pr["threshold"][i]),
                "accepted": int(pr["accepted"][i]),
                "correct": int(round(pr["recall"][i] * len(confidence))),
            }
        else:
            out[f"{lv:g}"] = {"share": 0.0, "threshold": float("inf"), "accepted": 0, "correct": 0}
    return out
