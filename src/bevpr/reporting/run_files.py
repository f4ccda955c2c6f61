"""The evaluation files of a run folder, written (atomically) and read in one place.

- ``<stage>_metrics.json``: flat ``{key: float}``: ``<stage>/<session>/<metric>`` for every evaluated
  query session, and the main (first) session's metrics also as ``<stage>/<metric>`` (what checkpoint
  monitors, docs and older tools read).
- ``<stage>_summary.json``: per session, every recall with its count k/n, its 95% Wilson interval
  (queries independent) and its 95% place-level block-bootstrap interval (blocks of
  ``block_m`` metres, the interval the tables show); the radius and the evaluated query set size.
- ``<stage>_queries.csv``: one row per query of every session: pose, top-k database ids, their
  distances (metres, descriptor), top-1 correct, first correct rank, yaw error, ``has_positive`` and
  ``nearest_positive_m`` (distance to the nearest database place; a positive iff <= revisit radius).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevpr.data.files import atomic_write_text
from bevpr.evaluation.retrieval import RetrievalResult, SessionEval, flat_metrics
from bevpr.evaluation.statistics import place_blocks, recall_interval_row

QUERY_COLUMNS = [
    "query_id",
    "session",
    "frame_id",
    "x",
    "y",
    "yaw",
    "top_k_db_ids",
    "top_k_dist_m",
    "top_k_desc_dist",
    "top1_correct",
    "first_correct_rank",
    "yaw_err_deg",
    "has_positive",
    "nearest_positive_m",
]
BLOCK_M = 10.0  # metres: side of the place cells of the block bootstrap
INTERVAL_NOTE = (
    "intervals: 95%; 'block' = place-level bootstrap over {block:g} m map cells (queries ~1 m apart share "
    "positives), 'wilson' = Wilson score interval (queries treated as independent)"
)


def recall_keys(result: RetrievalResult) -> list[str]:
    """The recall metric keys of a result in report order (R@N, R@1%, per radius, per branch)."""
    return list(result.counts)


def session_summary(ev: SessionEval, block_m: float = BLOCK_M, n_boot: int = 2000) -> dict:
    """``{key: {value, k, n, radius, wilson, block}}`` for every recall of one session."""
    res = ev.result
    out = {}
    for key in recall_keys(res):
        correct, evaluated = res.hits(key)
        blocks = place_blocks(ev.xy[evaluated], block_m)
        row = recall_interval_row(correct[evaluated], blocks, n_boot=n_boot)
        _, _, tail = key.partition("_at_")
        row["radius_m"] = float(tail[:-1]) if tail else res.revisit_radius
        out[key] = row
    return out


def write_stage_files(
    out_dir: Path, stage: str, evals: Mapping[str, SessionEval], queries_csv: bool = True, extra: dict | None = None
) -> dict:
    """Write ``<stage>_metrics.json``, ``<stage>_summary.json`` and (``queries_csv``) ``<stage>_queries.csv``;
    returns the flat metrics. ``extra`` (e.g. ``{"precision": "bf16-mixed"}``) goes into the summary's header."""
    out_dir = Path(out_dir)
    metrics = flat_metrics(stage, evals)
    atomic_write_text(out_dir / f"{stage}_metrics.json", json.dumps(_finite(metrics), indent=1))
    summary = {
        "main_session": next(iter(evals)),
        "note": INTERVAL_NOTE.format(block=BLOCK_M),
        **(extra or {}),
        "sessions": {name: session_summary(ev) for name, ev in evals.items()},
    }
    atomic_write_text(out_dir / f"{stage}_summary.json", json.dumps(summary, indent=1))
    if queries_csv:
        atomic_write_text(out_dir / f"{stage}_queries.csv", queries_csv_text(evals.values()))
    return metrics


def write_recall_results(trainer, out_dir: Path, stages=("test",)) -> dict[str, dict]:
    """Write the stage files of every stage the trainer's :class:`RecallCallback` evaluated (rank 0 only);
    returns ``{stage: flat metrics}``. Called by the entry points after ``trainer.test`` / ``validate``."""
    from bevpr.evaluation.callbacks import RecallCallback

    out = {}
    for cb in trainer.callbacks:
        if not isinstance(cb, RecallCallback):
            continue
        for stage in stages:
            evals = cb.evaluations.get(stage)
            if evals and trainer.is_global_zero:
                model = getattr(trainer.lightning_module, "model", None)
                extra = {"precision": getattr(model, "precision", "32-true")}  # the numerics the results came from
                out[stage] = write_stage_files(out_dir, stage, evals, extra=extra)
    return out


def _finite(d: Mapping[str, float]) -> dict:
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def queries_csv_text(evals) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(QUERY_COLUMNS)
    for ev in evals:
        q = ev.result.queries
        ids = ev.db_ids[q["top_k"]]  # (M, k) names
        f3 = np.char.mod("%.3f", q["top_k_dist_m"])
        f5 = np.char.mod("%.5f", q["top_k_desc_dist"])
        yaw_err = ["" if math.isnan(v) else f"{v:.3f}" for v in q["yaw_err_deg"]]
        rank = ["" if r == 0 else str(int(r)) for r in q["first_correct_rank"]]
        for r in range(len(ev.query_id)):
            w.writerow(
                [
                    ev.query_id[r],
                    ev.session,
                    int(ev.frame_id[r]),
                    f"{ev.xy[r, 0]:.3f}",
                    f"{ev.xy[r, 1]:.3f}",
                    f"{ev.yaw[r]:.5f}",
                    ";".join(ids[r]),
                    ";".join(f3[r]),
                    ";".join(f5[r]),
                    int(q["top1_correct"][r]),
                    rank[r],
                    yaw_err[r],
                    int(q["has_positive"][r]),
                    f"{q['nearest_positive_m'][r]:.3f}",
                ]
            )
    return buf.getvalue()


class MissingColumn(ValueError):
    """A per-query table lacks the values a statistic needs (e.g. no yaw errors: the test dropped its BEVs)."""


@dataclass
class QueryTable:
    """``<stage>_queries.csv`` of one run, per session: (M,) arrays ``query_id``, ``xy`` (M, 2),
    ``has_positive``, ``top1_correct``, ``first_correct_rank`` (0: none), ``nearest_positive_m``,
    ``yaw_err_deg`` (degrees; nan where the run wrote none)."""

    path: Path
    sessions: dict[str, dict[str, np.ndarray]]

    def _session(self, session: str) -> dict[str, np.ndarray]:
        if session not in self.sessions:
            raise KeyError(f"{self.path}: no queries of session '{session}' (has {sorted(self.sessions)})")
        return self.sessions[session]

    def hits(self, session: str, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(query ids of the evaluated queries, their R@n hits) of a session at the revisit radius."""
        s = self._session(session)
        ev = s["has_positive"]
        rank = s["first_correct_rank"][ev]
        return s["query_id"][ev], (rank > 0) & (rank <= n)

    def yaw_hits(self, session: str, max_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """(query ids of the evaluated queries, localized with a yaw error under ``max_deg`` degrees): top-1
        correct and its relative yaw error (degrees) below the threshold. A clear error when the run wrote no yaw
        error for its correct queries (the test dropped its polar BEVs)."""
        s = self._session(session)
        ev = s["has_positive"]
        ok, err = s["top1_correct"][ev], s["yaw_err_deg"][ev]
        if ok.any() and not np.isfinite(err[ok]).any():
            raise MissingColumn(
                f"{self.path}: session '{session}' has no yaw errors (column yaw_err_deg is empty: the test dropped "
                "its polar BEVs; raise callbacks.recall.max_polar_mb and test again)"
            )
        with np.errstate(invalid="ignore"):
            return s["query_id"][ev], ok & (err < max_deg)


def read_query_table(path: Path) -> QueryTable:
    """Read a ``test_queries.csv``; a clear error when it lacks the ``has_positive`` column (older runs)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such per-query table (was the run tested?)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and "has_positive" not in rows[0]:
        raise ValueError(f"{path}: no 'has_positive' column (written by an older bevpr); re-run bevpr.evaluate")
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["session"], []).append(r)
    sessions = {}
    for name, rs in by.items():
        sessions[name] = {
            "query_id": np.array([r["query_id"] for r in rs]),
            "xy": np.array([[float(r["x"]), float(r["y"])] for r in rs]).reshape(-1, 2),
            "has_positive": np.array([r["has_positive"] == "1" for r in rs], bool),
            "top1_correct": np.array([r["top1_correct"] == "1" for r in rs], bool),
            "first_correct_rank": np.array([int(r["first_correct_rank"] or 0) for r in rs], np.int64),
            "nearest_positive_m": np.array([float(r["nearest_positive_m"]) for r in rs]),
            "yaw_err_deg": np.array([float(r["yaw_err_deg"]) if r.get("yaw_err_deg") else np.nan for r in rs]),
        }
    return QueryTable(path, sessions)
