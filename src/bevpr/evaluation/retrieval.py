"""Retrieval evaluation of one query set against one database, as a pure function of arrays.

:func:`evaluate_retrieval` searches the query descriptors among the database descriptors (exact L2,
FAISS) and returns a :class:`RetrievalResult`: the metrics (keys without a stage prefix) and the
per-query table that ``test_queries.csv`` is written from (``bevpr.reporting.run_files``).

Protocol: a retrieved database place is correct when it lies within the radius (planar metres) of the
query. A query with no database place within the radius has no positive and is excluded from the
recall at that radius (and counted); every radius re-filters its own query set, and its size is
reported next to its recall (``queries_evaluated_at_<r>m``). Metric keys:

- ``R@<N>`` for each N, ``R@1%`` (N = ``n@1%`` = max(round(|db| / 100), 1)), at the revisit radius;
- ``queries_evaluated``, ``queries_excluded`` at the revisit radius;
- ``R@1_at_<r>m``, ``R@5_at_<r>m``, ``queries_evaluated_at_<r>m`` for each radius r;
- ``yaw_err_p25|p50|p75`` (degrees, top-1 correct queries) and ``yaw_err_all_p50`` (queries with a
  positive) when polar BEVs are given;
- ``branch_<name>/R@1|5`` for each extra descriptor set (fusion branches).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from bevpr.evaluation.index import FlatL2Index
from bevpr.evaluation.recall import one_percent_n
from bevpr.evaluation.yaw_error import PolarRows, estimate_pair_yaws, yaw_error_summary, yaw_errors_deg


def radius_key(r: float) -> str:
    """``5.0`` -> ``"5"``, ``2.5`` -> ``"2.5"`` (the radius part of metric keys)."""
    return f"{float(r):g}"


@dataclass
class RetrievalResult:
    """Metrics and per-query table of one query set against one database.

    ``queries`` holds (M,) arrays unless stated: ``has_positive`` (bool, at the revisit radius),
    ``nearest_positive_m`` (distance to the nearest database place; it is a positive iff
    ``<= revisit_radius``), ``top_k`` (M, k) database indices best first, ``top_k_dist_m`` (M, k)
    their planar distances, ``top_k_desc_dist`` (M, k) descriptor L2 distances, ``top1_correct``
    (bool), ``first_correct_rank`` (1-based rank of the first correct place within the search depth,
    0 when none), ``yaw_err_deg`` (NaN where not estimated). ``counts[key] = (k, n)`` for every
    recall key: k queries localized among n evaluated. ``branch_hits[key]`` (M,) bool for the
    ``branch_<name>/R@1|5`` keys (fusion branches' own retrievals).
    """

    metrics: dict[str, float]
    counts: dict[str, tuple[int, int]]
    queries: dict[str, np.ndarray]
    revisit_radius: float
    search_depth: int
    radii: list[float] = field(default_factory=list)
    branch_hits: dict[str, np.ndarray] = field(default_factory=dict)

    def hits(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(M,) bool ``correct`` and (M,) bool ``evaluated`` masks of a recall key (``R@5``,
        ``R@1_at_10m``, ``R@1%``); the recall is ``correct[evaluated].mean()``."""
        q = self.queries
        if key in self.branch_hits:
            return self.branch_hits[key].copy(), q["has_positive"].copy()
        n, radius = _parse_key(key, self.metrics)
        if radius is None or radius == self.revisit_radius:
            rank = q["first_correct_rank"]
            return (rank > 0) & (rank <= n), q["has_positive"].copy()
        dist = q["top_k_dist_m"]
        if n > dist.shape[1]:
            raise ValueError(f"{key}: the per-query table keeps only the top {dist.shape[1]}")
        return (dist[:, :n] <= radius).any(axis=1), q["nearest_positive_m"] <= radius


@dataclass
class SessionEval:
    """One query session's evaluation: its :class:`RetrievalResult` and who its queries are.

    ``query_id`` / ``frame_id`` / ``xy`` (M, 2) metres / ``yaw`` (M,) radians per query; ``db_ids`` (N,)
    the database frame names that ``result.queries["top_k"]`` indexes; ``query_index`` (M,) / ``db_index``
    (N,) the frames' indices in their split (None outside a split)."""

    session: str
    result: RetrievalResult
    query_id: np.ndarray
    frame_id: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    db_ids: np.ndarray
    query_index: np.ndarray | None = None
    db_index: np.ndarray | None = None


def flat_metrics(stage: str, evals: Mapping[str, SessionEval] | Mapping[str, RetrievalResult]) -> dict[str, float]:
    """``<stage>/<session>/<key>`` for every session and ``<stage>/<key>`` for the first (main) one."""
    out: dict[str, float] = {}
    for i, (name, ev) in enumerate(evals.items()):
        res = ev.result if isinstance(ev, SessionEval) else ev
        for k, v in res.metrics.items():
            if i == 0:
                out[f"{stage}/{k}"] = float(v)
            out[f"{stage}/{name}/{k}"] = float(v)
    return out


def _parse_key(key: str, metrics: Mapping[str, float]) -> tuple[int, float | None]:
    head, _, tail = key.partition("_at_")
    radius = float(tail[:-1]) if tail else None
    if not head.startswith("R@"):
        raise ValueError(f"not a recall key: '{key}'")
    n = head[2:]
    return (int(metrics["n@1%"]) if n == "1%" else int(n)), radius


def _as_torch(x) -> torch.Tensor:
    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.asarray(x))


def _lazy_rows(x) -> PolarRows:
    """Polar BEVs as :class:`PolarRows` (indexing them gathers nothing until a batch is sliced)."""
    return x if isinstance(x, PolarRows) else PolarRows(_as_torch(x), np.arange(len(x)))


def evaluate_retrieval(
    db_desc: np.ndarray,
    q_desc: np.ndarray,
    db_xy: np.ndarray,
    q_xy: np.ndarray,
    *,
    n_values: Sequence[int] = (1, 5, 10, 25),
    radii: Sequence[float] = (2.0, 5.0, 10.0, 20.0),
    revisit_radius: float = 2.0,
    top_k: int = 10,
    db_yaw: np.ndarray | None = None,
    q_yaw: np.ndarray | None = None,
    db_polar: np.ndarray | torch.Tensor | PolarRows | None = None,
    q_polar: np.ndarray | torch.Tensor | PolarRows | None = None,
    db_branches: Mapping[str, np.ndarray] | None = None,
    q_branches: Mapping[str, np.ndarray] | None = None,
    ranking: tuple[np.ndarray, np.ndarray] | None = None,
) -> RetrievalResult:
    """Evaluate query descriptors (M, D) against database descriptors (N, D).

    Args:
        db_xy, q_xy: (N, 2), (M, 2) planar positions, metres (map frame).
        n_values: N of Recall@N at the revisit radius; clipped to N <= |db|.
        radii: metres; R@1 / R@5 and the evaluated query count at each.
        revisit_radius: metres; the main radius (``has_positive``, ``R@N``).
        top_k: retrieved places kept per query in the table (at least 5; the search goes deeper when a metric
            needs it).
        db_yaw, q_yaw: (N,), (M,) radians, with ``db_polar`` / ``q_polar`` (N, ...) / (M, ...) polar BEVs:
            yaw error of each query's top-1 pair by phase correlation.
        db_branches, q_branches: name -> (N, Db) / (M, Db) descriptors of one branch each (R@1/5 per branch).
        ranking: (neighbours (M, depth) int, distances (M, depth)) best first, for a method that does not rank
            by L2 on descriptors (e.g. Scan Context, ``bevpr.baselines.scan_context``); ``db_desc`` / ``q_desc``
            then only give the set sizes. depth = min(max(n_values, n@1%, top_k, 5), |db|).
    Raises:
        ValueError: empty sets, mismatched lengths, or no query with a positive at the revisit radius.
    """
    db_desc = np.asarray(db_desc, dtype=np.float32)
    q_desc = np.asarray(q_desc, dtype=np.float32)
    db_xy = np.asarray(db_xy, dtype=np.float64)[:, :2]
    q_xy = np.asarray(q_xy, dtype=np.float64)[:, :2]
    if len(db_desc) == 0 or len(q_desc) == 0:
        raise ValueError(f"retrieval: empty database ({len(db_desc)}) or query ({len(q_desc)}) set")
    if len(db_desc) != len(db_xy) or len(q_desc) != len(q_xy):
        raise ValueError(
            f"retrieval: {len(db_desc)} database / {len(q_desc)} query descriptors but "
            f"{len(db_xy)} / {len(q_xy)} positions"
        )
    revisit = float(revisit_radius)
    n_values = [int(n) for n in n_values]
    n1p = one_percent_n(len(db_desc))
    depth = min(max(n_values + [n1p, int(top_k), 5]), len(db_desc))
    if ranking is None:
        index = FlatL2Index(db_desc.shape[1])
        index.add(db_desc)
        desc_dist, nn = index.search(q_desc, depth)
    else:
        nn, desc_dist = np.asarray(ranking[0], dtype=np.int64), np.asarray(ranking[1], dtype=np.float32)
        if nn.shape != (len(q_desc), depth) or desc_dist.shape != nn.shape:
            raise ValueError(
                f"retrieval: ranking must be two ({len(q_desc)}, {depth}) arrays, got {nn.shape}, {desc_dist.shape}"
            )
    geo = np.linalg.norm(db_xy[nn] - q_xy[:, None, :], axis=-1)  # (M, depth) metres
    nearest, _ = cKDTree(db_xy).query(q_xy, k=1)
    has_pos = nearest <= revisit
    if not has_pos.any():
        raise ValueError(
            f"retrieval: none of the {len(q_xy)} queries has a database place within {revisit} m "
            f"(nearest is {nearest.min():.1f} m away); the query and database sets do not overlap"
        )
    correct = geo <= revisit
    first = np.where(correct.any(axis=1), correct.argmax(axis=1) + 1, 0)
    metrics: dict[str, float] = {}
    counts: dict[str, tuple[int, int]] = {}
    n_eval = int(has_pos.sum())

    def put(key: str, hit: np.ndarray, evaluated: np.ndarray) -> None:
        n = int(evaluated.sum())
        k = int(hit[evaluated].sum())
        counts[key] = (k, n)
        metrics[key] = k / n if n else float("nan")

    for n in n_values:
        put(f"R@{n}", (first > 0) & (first <= min(n, depth)), has_pos)
    put("R@1%", (first > 0) & (first <= n1p), has_pos)
    metrics["n@1%"] = float(n1p)
    metrics["queries_evaluated"] = float(n_eval)
    metrics["queries_excluded"] = float(len(q_xy) - n_eval)
    for r in radii:
        ev = nearest <= float(r)
        rk = radius_key(r)
        metrics[f"queries_evaluated_at_{rk}m"] = float(ev.sum())
        if ev.any():
            within = geo <= float(r)
            put(f"R@1_at_{rk}m", within[:, 0], ev)
            put(f"R@5_at_{rk}m", within[:, : min(5, depth)].any(axis=1), ev)
    branch_hits: dict[str, np.ndarray] = {}
    for name, bdb in (db_branches or {}).items():
        bq = np.asarray((q_branches or {})[name], dtype=np.float32)
        bindex = FlatL2Index(bdb.shape[1])
        bindex.add(np.asarray(bdb, dtype=np.float32))
        _, bnn = bindex.search(bq, min(5, len(db_desc)))
        bcorrect = np.linalg.norm(db_xy[bnn] - q_xy[:, None, :], axis=-1) <= revisit
        branch_hits[f"branch_{name}/R@1"] = bcorrect[:, 0]
        branch_hits[f"branch_{name}/R@5"] = bcorrect.any(axis=1)
        put(f"branch_{name}/R@1", bcorrect[:, 0], has_pos)
        put(f"branch_{name}/R@5", bcorrect.any(axis=1), has_pos)
    yaw_err = np.full(len(q_xy), np.nan)
    if q_polar is not None and db_polar is not None and q_yaw is not None and db_yaw is not None:
        top1 = torch.from_numpy(nn[:, 0])
        est = estimate_pair_yaws(_lazy_rows(q_polar), _lazy_rows(db_polar)[top1])
        yaw_err = yaw_errors_deg(est, np.asarray(q_yaw), np.asarray(db_yaw)[nn[:, 0]])
        metrics.update(yaw_error_summary(yaw_err[correct[:, 0]], yaw_err[has_pos]))
    k = min(max(int(top_k), 5), depth)  # the R@5-at-radius recalls are recomputed from the table
    queries = {
        "has_positive": has_pos,
        "nearest_positive_m": nearest,
        "top_k": nn[:, :k],
        "top_k_dist_m": geo[:, :k],
        "top_k_desc_dist": desc_dist[:, :k],
        "top1_correct": correct[:, 0],
        "first_correct_rank": first,
        "yaw_err_deg": yaw_err,
    }
    return RetrievalResult(metrics, counts, queries, revisit, depth, [float(r) for r in radii], branch_hits)
