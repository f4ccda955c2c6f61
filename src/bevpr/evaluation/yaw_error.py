"""Yaw estimation error between a query and its retrieved place (degrees)."""

from __future__ import annotations

import math

import numpy as np
import torch


class PolarRows:
    """Rows ``rows`` of a polar BEV tensor (N, C, R, S), gathered only when sliced: the yaw error reads a
    session's query and top-1 BEVs batch by batch instead of copying them (a fusion test split's polar
    BEVs are gigabytes). ``len``, slicing and integer-array indexing (which composes the rows) work as on
    the gathered tensor."""

    def __init__(self, base: torch.Tensor, rows: np.ndarray | torch.Tensor):
        self.base = base
        self.rows = torch.as_tensor(np.asarray(rows), dtype=torch.long)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, key):
        if isinstance(key, slice):
            return self.base[self.rows[key]]
        return PolarRows(self.base, self.rows[torch.as_tensor(np.asarray(key), dtype=torch.long)])


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Absolute angular difference wrapped into [0, 180] degrees."""
    a = np.abs(np.mod(np.asarray(a, dtype=np.float64) + 180.0, 360.0) - 180.0)
    return a


def estimate_pair_yaws(query_polar: torch.Tensor, ref_polar: torch.Tensor, batch_size: int = 64) -> np.ndarray:
    """Yaw (radians) of each query rig relative to its reference, by phase correlation, (B,)."""
    from bevpr.models.yaw import estimate_yaw

    out = []
    for s in range(0, len(query_polar), batch_size):
        out.append(estimate_yaw(query_polar[s : s + batch_size].float(), ref_polar[s : s + batch_size].float()))
    return torch.cat(out).cpu().numpy().astype(np.float64) if out else np.zeros(0)


def yaw_errors_deg(estimated: np.ndarray, query_yaw: np.ndarray, ref_yaw: np.ndarray) -> np.ndarray:
    """|estimated - (yaw_q - yaw_ref)| wrapped to [0, 180] degrees; inputs in radians."""
    gt = np.asarray(query_yaw, dtype=np.float64) - np.asarray(ref_yaw, dtype=np.float64)
    return wrap_deg(np.degrees(np.asarray(estimated, dtype=np.float64) - gt))


def yaw_error_summary(errors_correct: np.ndarray, errors_all: np.ndarray) -> dict[str, float]:
    """Quartiles p25/p50/p75 (degrees) over queries whose top-1 is correct, and the median over all."""
    out = {}
    if len(errors_correct):
        for q in (25, 50, 75):
            out[f"yaw_err_p{q}"] = float(np.percentile(errors_correct, q))
    else:
        for q in (25, 50, 75):
            out[f"yaw_err_p{q}"] = math.nan
    out["yaw_err_all_p50"] = float(np.percentile(errors_all, 50)) if len(errors_all) else math.nan
    return out
