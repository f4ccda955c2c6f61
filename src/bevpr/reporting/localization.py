"""Writers of localization results: per-query CSV (atomic)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bevpr.data.format import atomic_write_bytes

CSV_COLUMNS = [
    "query_id",
    "session",
    "frame_id",
    "timestamp_us",
    "gt_x",
    "gt_y",
    "gt_yaw_deg",
    "top_k_db_frame_ids",
    "top_k_desc_dist",
    "est_x",
    "est_y",
    "est_yaw_deg",
    "relative_yaw_deg",
    "db_yaw_deg",
    "position_error_m",
    "heading_error_deg",
]


def _fmt(v) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.4f}"


def write_results_csv(
    path: str | Path, results: Sequence, dataset, pos_err: np.ndarray, head_err: np.ndarray, radius: float
) -> Path:
    """One row per query of ``dataset`` (a PlaceDataset over one session): ids, ground truth, top-k,
    estimate and errors; written atomically."""
    split = dataset.split
    sess = split.sessions[0]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*CSV_COLUMNS, f"within_{radius:g}m"])
    for i, r in enumerate(results):
        f = int(split.frame[i])
        w.writerow(
            [
                i,
                sess.name,
                sess.frames[f].frame_id,
                int(sess.timestamps_us[f]),
                _fmt(split.xy[i, 0]),
                _fmt(split.xy[i, 1]),
                _fmt(math.degrees(split.yaw[i])),
                " ".join(str(int(v)) for v in r.db_frame_ids),
                " ".join(f"{v:.5f}" for v in r.distances),
                _fmt(r.position[0]),
                _fmt(r.position[1]),
                "" if r.heading is None else _fmt(math.degrees(r.heading)),
                "" if r.relative_yaw is None else _fmt(math.degrees(r.relative_yaw)),
                _fmt(math.degrees(r.db_yaw)),
                _fmt(pos_err[i]),
                _fmt(head_err[i]),
                int(bool(np.isfinite(pos_err[i]) and pos_err[i] <= radius)),
            ]
        )
    atomic_write_bytes(path, buf.getvalue().encode())
    return Path(path)
