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
