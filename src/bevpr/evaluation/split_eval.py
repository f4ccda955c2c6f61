"""Evaluate the descriptors of an evaluation :class:`~bevpr.data.place_dataset.Split`, per query session.

An evaluation split holds one database session's frames and the frames of one or more query
sessions. Each query session is evaluated on its own against the whole database
(:func:`~bevpr.evaluation.retrieval.evaluate_retrieval`); the first query session is the main one.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from bevpr.evaluation.retrieval import SessionEval, evaluate_retrieval
from bevpr.evaluation.yaw_error import PolarRows

log = logging.getLogger(__name__)


def query_sessions(split) -> list[tuple[str, np.ndarray]]:
    """(session name, its query frame indices into the split) in the split's order."""
    q = split.query_idx
    sids = split.session_id[q]
    _, first = np.unique(sids, return_index=True)
    return [(split.sessions[int(sids[i])].name, q[sids == sids[i]]) for i in sorted(first)]


def evaluate_split(
    split,
    index: np.ndarray,
    desc: np.ndarray,
    *,
    polar: torch.Tensor | np.ndarray | None = None,
    branches: Mapping[str, np.ndarray] | None = None,
    n_values: Sequence[int] = (1, 5, 10, 25),
    radii: Sequence[float] = (2.0, 5.0, 10.0, 20.0),
    revisit_radius: float = 2.0,
    top_k: int = 10,
    stage: str = "eval",
) -> dict[str, SessionEval]:
    """Per query session, its :class:`SessionEval` (ordered; the first is the main session).

    Args:
        split: the evaluation split (``db_idx``, ``query_idx``, ``xy``, ``yaw``, frame names).
        index: (K,) sorted unique split indices whose descriptors were computed (all, unless batches
            were limited); ``desc`` (K, D), ``polar`` (K, ...) and ``branches`` name -> (K, Db) align with it.
    Returns an empty dict (with a warning) when no database or no query frame was computed.
    """
    index = np.asarray(index, dtype=np.int64)
    db = np.asarray(split.db_idx, dtype=np.int64)
    db = db[np.isin(db, index)]
    sessions = [(n, q[np.isin(q, index)]) for n, q in query_sessions(split)]
    n_q = sum(len(q) for _, q in sessions)
    if len(db) == 0 or n_q == 0:
        log.warning("%s: no database (%d) or query (%d) descriptors collected; recall skipped", stage, len(db), n_q)
        return {}
    if len(db) < len(split.db_idx) or n_q < len(split.query_idx):
        log.warning(
            "%s: evaluating on %d/%d database and %d/%d query frames (limited batches)",
            stage,
            len(db),
            len(split.db_idx),
            n_q,
            len(split.query_idx),
        )
    dbk = np.searchsorted(index, db)
    polar_t = None if polar is None else (polar if isinstance(polar, torch.Tensor) else torch.from_numpy(polar))
    db_ids = np.array([split.frame_name(int(i)) for i in db])
    out: dict[str, SessionEval] = {}
    for name, qs in sessions:
        if len(qs) == 0:
            continue
        qk = np.searchsorted(index, qs)
        try:
            res = evaluate_retrieval(
                desc[dbk],
                desc[qk],
                split.xy[db],
                split.xy[qs],
                n_values=n_values,
                radii=radii,
                revisit_radius=revisit_radius,
                top_k=top_k,
                db_yaw=split.yaw[db],
                q_yaw=split.yaw[qs],
                db_polar=None if polar_t is None else PolarRows(polar_t, dbk),  # gathered batch by batch
                q_polar=None if polar_t is None else PolarRows(polar_t, qk),
                db_branches={k: v[dbk] for k, v in (branches or {}).items()},
                q_branches={k: v[qk] for k, v in (branches or {}).items()},
            )
        except ValueError as e:
            raise ValueError(f"{stage}, query session '{name}': {e}") from e
        out[name] = session_eval(split, name, res, qs, db, db_ids)
    return out


def session_eval(split, name: str, result, qs: np.ndarray, db: np.ndarray, db_ids: np.ndarray) -> SessionEval:
    """The :class:`SessionEval` of query session ``name``: ``result`` with the identities and poses of its
    queries ``qs`` (split indices) against the database frames ``db`` (split indices, names ``db_ids``)."""
    return SessionEval(
        session=name,
        result=result,
        query_id=np.array([split.frame_name(int(i)) for i in qs]),
        frame_id=np.array([split.frame_id(int(i)) for i in qs], dtype=np.int64),
        xy=np.asarray(split.xy[qs], dtype=np.float64),
        yaw=np.asarray(split.yaw[qs], dtype=np.float64),
        db_ids=db_ids,
        query_index=qs,
        db_index=db,
    )
