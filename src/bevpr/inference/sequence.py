"""Temporal filtering of localizations over consecutive query frames (an HMM over the top-k candidates).

States at frame t are its k candidates, each with a metric map pose (or the map frame's position).
Emission: ``log e_tj = peak_weight * peak_tj - distance_weight * d_tj`` (BEV correlation peak and
descriptor distance of candidate j). Transition from candidate i at t-1 to j at t: a Gaussian on the
distance between their map positions, ``-|p_tj - p_(t-1)i|^2 / (2 motion_sigma^2)``, mixed with a
uniform ``floor`` so that the filter recovers from a wrong track. The filter runs forward over the last
``window`` frames only (causal, short memory: a frame's answer depends on it and the ``window - 1``
frames before it), and restarts where consecutive frames are more than ``max_gap_s`` apart.
The chosen candidate (highest filtered probability) becomes the result's pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from bevpr.inference.errors import LocalizeError


@dataclass(frozen=True)
class SequenceConfig:
    """The ``sequence`` group of ``conf/localize.yaml`` (``sequence=hmm``)."""

    window: int = 3
    motion_sigma_m: float = 2.0
    peak_weight: float = 100.0
    distance_weight: float = 0.0
    floor: float = 0.05
    max_gap_s: float = 2.0


def filter_sequence(results: Sequence, timestamps_us: np.ndarray, cfg: SequenceConfig) -> np.ndarray:
    """Filtered choice (M,) of candidate rank per result (results of frames in time order with metric
    candidates, timestamps (M,) microseconds); changes nothing (see :func:`apply_choice`)."""
    M = len(results)
    if M and any(r.candidates is None for r in results):
        raise LocalizeError("sequence filtering needs metric poses of the candidates (a BEV model and pose != none)")
    xy = [np.stack([r.candidates["x"], r.candidates["y"]], -1) for r in results]
    log_e = [
        cfg.peak_weight * r.candidates["peak"] - cfg.distance_weight * np.asarray(r.distances, np.float64)
        for r in results
    ]
    ts = np.asarray(timestamps_us, np.float64) * 1e-6
    start = np.r_[True, np.diff(ts) > cfg.max_gap_s] if M else np.zeros(0, bool)  # a new run starts here
    run_start = np.maximum.accumulate(np.where(start, np.arange(M), 0)) if M else start
    log_floor = np.log(cfg.floor)
    choice = np.zeros(M, np.int64)
    for t in range(M):  # sequential by nature; each step is a k x k log-sum-exp
        t0 = max(int(run_start[t]), t - cfg.window + 1)
        la = log_e[t0] - logsumexp(log_e[t0])
        for s in range(t0 + 1, t + 1):
            d2 = ((xy[s][None, :, :] - xy[s - 1][:, None, :]) ** 2).sum(-1)  # (k_prev, k)
            log_T = np.logaddexp(np.log1p(-cfg.floor) - d2 / (2 * cfg.motion_sigma_m**2), log_floor)
            log_T -= logsumexp(log_T, axis=1, keepdims=True)
            la = logsumexp(la[:, None] + log_T, axis=0) + log_e[s]
            la -= logsumexp(la)
        choice[t] = int(np.argmax(la))
    return choice


def apply_choice(
    results: Sequence, choice: np.ndarray, map_yaws: np.ndarray, fuse: tuple[float, float] | None = None
) -> None:
    """Set each result's pose to its chosen candidate's metric pose (in place); ``fuse`` (radius m,
    beta): the position is the peak-weighted mean of the candidates near the chosen one
    (:func:`bevpr.inference.pose.fuse_candidates`)."""
    from bevpr.inference.pose import fuse_candidates

    for r, j in zip(results, choice):
        j = int(j)
        c = r.candidates
        r.map_rank = j
        r.db_yaw = float(map_yaws[int(r.db_indices[j])])
        r.position = (float(c["x"][j]), float(c["y"][j]))
        r.heading, r.relative_yaw = float(c["yaw"][j]), float(c["relative_yaw"][j])
        if fuse is not None and fuse[0] > 0:  # as Localizer.localize_embedded: fused position and heading
            fx, fy, fyaw = fuse_candidates(
                c["x"][None], c["y"][None], c["yaw"][None], c["peak"][None], np.array([j]), *fuse
            )
            r.position, r.heading = (float(fx[0]), float(fy[0])), float(fyaw[0])
