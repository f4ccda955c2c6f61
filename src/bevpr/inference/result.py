"""The answer of the :class:`~bevpr.inference.localizer.Localizer` for one query."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class LocalizationResult:
    """One query's answer.

    Attributes:
        db_indices: (k,) rows of the map, best first.
        db_frame_ids: (k,) frame ids of those database frames (the session's ``frame_id``).
        distances: (k,) descriptor (Euclidean) distances.
        position: (x, y) metres in the map frame.
        heading: radians in (-pi, pi], CCW from map +x; None for panorama models.
        relative_yaw: radians, the query rig's yaw relative to the top-1 database frame; None for
            panorama models.
        db_yaw: radians, the yaw of the map frame the pose is relative to.
        map_rank: position in ``db_indices`` of that map frame (0 unless re-ranking by the BEV
            correlation peak chose another candidate).
        candidates: per candidate (k,) metric-pose results: ``x``, ``y`` (m), ``yaw`` (rad), ``peak``,
            ``sharpness``, ``yaw_ratio`` (see :class:`~bevpr.inference.pose.RelativePose`); None when
            no metric pose was estimated (panorama models, ``pose=None``).
        confidence: score in [0, 1] (probability that the pose is within the success thresholds, when
            a calibrated confidence model is set), else None.
        timings_ms: this query's share of the batch's time per stage (descriptor, retrieval, pose).
    """

    db_indices: np.ndarray
    db_frame_ids: np.ndarray
    distances: np.ndarray
    position: tuple[float, float]
    heading: float | None
    relative_yaw: float | None
    db_yaw: float
    map_rank: int = 0
    candidates: dict | None = None
    confidence: float | None = None
    timings_ms: dict = field(default_factory=dict)
