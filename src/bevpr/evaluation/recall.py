"""Recall@N for place retrieval (pure functions; docs/design.md interface).

A query is localized at N if any of its top-N retrieved database places lies within ``radius``
metres (planar). Queries with no database place within ``radius`` at all are excluded (and
counted); at each radius the query set is re-filtered at that radius.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from bevpr.evaluation.index import FlatL2Index


class RecallResult(dict):
    """``{n: recall in [0, 1]}`` plus ``evaluated`` and ``excluded`` query counts and ``radius``."""

    def __init__(self, values: dict, evaluated: int, excluded: int, radius: float):
        super().__init__(values)
        self.evaluated = int(evaluated)
        self.excluded = int(excluded)
        self.radius = float(radius)

    def __repr__(self) -> str:
        return f"RecallResult({dict(self)}, evaluated={self.evaluated}, excluded={self.excluded}, radius={self.radius})"


def one_percent_n(num_db: int) -> int:
    """N of Recall@1%: max(round(|db| / 100), 1) (PointNetVLAD protocol)."""
    return max(int(round(num_db / 100.0)), 1)


def has_true_match(query_xy: np.ndarray, db_xy: np.ndarray, radius: float) -> np.ndarray:
    """(M,) bool: query has at least one database place within ``radius`` metres."""
    tree = cKDTree(np.asarray(db_xy, dtype=np.float64)[:, :2])
    d, _ = tree.query(np.asarray(query_xy, dtype=np.float64)[:, :2], k=1)
    return d <= radius


def recall_from_retrieval(
    retrieved: np.ndarray, query_xy: np.ndarray, db_xy: np.ndarray, n_values: Sequence[int], radius: float
) -> RecallResult:
    """Recall@N from retrieved database indices (M, K), best first, K >= max(n_values) or |db|.

    Raises ValueError when no query has a database place within ``radius``.
    """
    retrieved = np.asarray(retrieved, dtype=np.int64)
    query_xy = np.asarray(query_xy, dtype=np.float64)[:, :2]
    db_xy = np.asarray(db_xy, dtype=np.float64)[:, :2]
    if len(query_xy) == 0 or len(db_xy) == 0:
        raise ValueError(f"recall: empty query ({len(query_xy)}) or database ({len(db_xy)}) set")
    valid = has_true_match(query_xy, db_xy, radius)
    n_eval = int(valid.sum())
    if n_eval == 0:
        raise ValueError(
            f"recall: none of the {len(query_xy)} queries has a database place within {radius} m; "
            "the query and database sessions do not overlap (check the split / session names)"
        )
    r = retrieved[valid]
    d = np.linalg.norm(db_xy[r] - query_xy[valid][:, None, :], axis=-1)  # (M', K)
    hit = d <= radius
    cum = np.cumsum(hit, axis=1) > 0
    out = {}
    for n in n_values:
        k = min(int(n), r.shape[1])
        out[int(n)] = float(cum[:, k - 1].mean())
    return RecallResult(out, evaluated=n_eval, excluded=len(query_xy) - n_eval, radius=radius)


def recall_at_n(
    query_desc: np.ndarray,
    db_desc: np.ndarray,
    query_xy: np.ndarray,
    db_xy: np.ndarray,
    n_values: Sequence[int] = (1, 5, 10, 25),
    radius: float = 2.0,
) -> RecallResult:
    """Recall@N by exact L2 search of query descriptors (M, D) in database descriptors (N, D).

    Args:
        query_xy, db_xy: (M, 2) and (N, 2) planar positions, metres.
        n_values: the N to report; each is clipped to the database size.
        radius: a retrieved place within this many metres is correct; queries with none in the
            database within it are excluded.
    Returns:
        :class:`RecallResult` ``{n: recall}`` with ``evaluated`` / ``excluded`` counts.
    """
    query_desc = np.asarray(query_desc, dtype=np.float32)
    db_desc = np.asarray(db_desc, dtype=np.float32)
    if len(query_desc) != len(query_xy) or len(db_desc) != len(db_xy):
        raise ValueError("recall_at_n: descriptors and positions must have the same length")
    index = FlatL2Index(db_desc.shape[1])
    index.add(db_desc)
    _, idx = index.search(query_desc, max(int(n) for n in n_values))
    return recall_from_retrieval(idx, query_xy, db_xy, n_values, radius)
