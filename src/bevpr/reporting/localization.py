"""Writers of localization results: per-query CSV and JSON, a trajectory PNG (all written atomically)."""

from __future__ import annotations

import csv
import io
import json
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
    "top_k_peak",
    "map_rank",
    "est_x",
    "est_y",
    "est_yaw_deg",
    "relative_yaw_deg",
    "db_yaw_deg",
    "confidence",
    "position_error_m",
    "heading_error_deg",
    "descriptor_ms",
    "retrieval_ms",
    "pose_ms",
]


def _fmt(v, digits: int = 4) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _deg(v):
    return None if v is None else math.degrees(v)


def query_records(results: Sequence, dataset, pos_err: np.ndarray, head_err: np.ndarray) -> list[dict]:
    """One JSON-ready dict per query: ids, ground truth, estimate, confidence, top-k, errors, timings."""
    split = dataset.split
    sess = split.sessions[0]
    out = []
    for i, r in enumerate(results):
        f = int(split.frame[i])
        c = r.candidates
        out.append(
            {
                "query_id": i,
                "session": sess.name,
                "frame_id": int(sess.frames[f].frame_id),
                "timestamp_us": int(sess.timestamps_us[f]),
                "ground_truth": {
                    "x": float(split.xy[i, 0]),
                    "y": float(split.xy[i, 1]),
                    "yaw_deg": _deg(float(split.yaw[i])),
                },
                "estimate": {"x": r.position[0], "y": r.position[1], "yaw_deg": _deg(r.heading)},
                "confidence": r.confidence,
                "map_rank": int(r.map_rank),
                "top_k": [
                    {
                        "db_frame_id": int(r.db_frame_ids[j]),
                        "descriptor_distance": float(r.distances[j]),
                        **(
                            {}
                            if c is None
                            else {
                                "x": float(c["x"][j]),
                                "y": float(c["y"][j]),
                                "yaw_deg": math.degrees(float(c["yaw"][j])),
                                "peak": float(c["peak"][j]),
                            }
                        ),
                    }
                    for j in range(len(r.db_indices))
                ],
                "position_error_m": None if not np.isfinite(pos_err[i]) else float(pos_err[i]),
                "heading_error_deg": None if not np.isfinite(head_err[i]) else float(head_err[i]),
                "timings_ms": {k: (None if not np.isfinite(v) else float(v)) for k, v in r.timings_ms.items()},
            }
        )
    return out


def write_results_json(path: str | Path, records: list[dict], summary: dict) -> Path:
    atomic_write_bytes(path, json.dumps({"summary": summary, "queries": records}, indent=1).encode())
    return Path(path)


def write_results_csv(
    path: str | Path, results: Sequence, dataset, pos_err: np.ndarray, head_err: np.ndarray, radius: float
) -> Path:
    """One row per query of ``dataset`` (a PlaceDataset over one session): ids, ground truth, top-k,
    estimate, confidence, errors and per-stage timings; written atomically."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*CSV_COLUMNS, f"within_{radius:g}m"])
    for rec, r in zip(query_records(results, dataset, pos_err, head_err), results):
        gt, est, tm = rec["ground_truth"], rec["estimate"], r.timings_ms
        c = r.candidates
        w.writerow(
            [
                rec["query_id"],
                rec["session"],
                rec["frame_id"],
                rec["timestamp_us"],
                _fmt(gt["x"]),
                _fmt(gt["y"]),
                _fmt(gt["yaw_deg"]),
                " ".join(str(int(v)) for v in r.db_frame_ids),
                " ".join(f"{v:.5f}" for v in r.distances),
                "" if c is None else " ".join(f"{v:.4f}" for v in c["peak"]),
                r.map_rank,
                _fmt(est["x"]),
                _fmt(est["y"]),
                "" if est["yaw_deg"] is None else _fmt(est["yaw_deg"]),
                "" if r.relative_yaw is None else _fmt(math.degrees(r.relative_yaw)),
                _fmt(math.degrees(r.db_yaw)),
                "" if r.confidence is None else _fmt(r.confidence),
                _fmt(pos_err[rec["query_id"]]),
                _fmt(head_err[rec["query_id"]]),
                _fmt(tm.get("descriptor"), 3),
                _fmt(tm.get("retrieval"), 3),
                _fmt(tm.get("pose"), 3),
                int(bool(np.isfinite(pos_err[rec["query_id"]]) and pos_err[rec["query_id"]] <= radius)),
            ]
        )
    atomic_write_bytes(path, buf.getvalue().encode())
    return Path(path)


def plot_trajectory(
    path: str | Path,
    est_xy: np.ndarray,
    gt_xy: np.ndarray | None,
    map_xy: np.ndarray,
    pos_err: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """PNG: map frames (grey), ground-truth query trajectory (black), estimates coloured by position
    error (metres, clipped at 5 m) with error segments to the ground truth. All (M, 2) map metres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(9, 6), dpi=110)
    ax.scatter(map_xy[:, 0], map_xy[:, 1], s=3, c="0.8", label="map frames")
    if gt_xy is not None:
        ax.plot(gt_xy[:, 0], gt_xy[:, 1], "-", c="k", lw=1, label="ground truth")
        ax.add_collection(LineCollection(np.stack([gt_xy, est_xy], 1), colors="tab:red", linewidths=0.5, alpha=0.6))
    err = np.zeros(len(est_xy)) if pos_err is None else np.nan_to_num(pos_err, nan=5.0)
    sc = ax.scatter(
        est_xy[:, 0], est_xy[:, 1], s=10, c=np.clip(err, 0, 5), cmap="viridis_r", vmin=0, vmax=5, label="estimate"
    )
    fig.colorbar(sc, ax=ax, label="position error (m, clipped at 5)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("map x (m)")
    ax.set_ylabel("map y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)
