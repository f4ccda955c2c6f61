"""Calibration of the metric pose on a validation region (never on test): the translation gain.

Learned BEVs stay partly anchored to their grid (a fixed pattern the scene does not move), which pulls
the phase-correlation shift towards zero. :func:`fit_translation_gain` measures that shrinkage on
queries with ground truth and returns the per-axis factor (forward, left; the map frame's axes) that
:class:`~bevpr.inference.pose.PoseConfig` ``translation_gain`` applies.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def fit_translation_gain(
    results: Sequence, xy_true: np.ndarray, map_positions: np.ndarray, map_yaws: np.ndarray, radius: float = 2.0
) -> tuple[float, float]:
    """Least-squares factors (g_forward, g_left) from estimated to true translations, in the chosen map
    frame's axes, over the results whose chosen map frame lies within ``radius`` metres of the truth.

    ``results`` must have been localized with gain (1, 1) and metric candidates; ``xy_true`` (M, 2)
    metres; ``map_positions`` (N, 2), ``map_yaws`` (N,) of the map.
    """
    rows = np.array([r.db_indices[r.map_rank] for r in results])
    est = np.array([(r.candidates["x"][r.map_rank], r.candidates["y"][r.map_rank]) for r in results], np.float64)
    xy_true = np.asarray(xy_true, np.float64)
    ok = np.linalg.norm(map_positions[rows] - xy_true, axis=1) <= radius
    c, s = np.cos(map_yaws[rows]), np.sin(map_yaws[rows])

    def local(p: np.ndarray) -> np.ndarray:
        d = p - map_positions[rows]
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)

    t_est, t_true = local(est)[ok], local(xy_true)[ok]
    if len(t_est) < 5:
        return 1.0, 1.0  # too few correct localizations to measure the shrinkage
    g = (t_est * t_true).sum(0) / np.maximum((t_est**2).sum(0), 1e-12)
    return float(g[0]), float(g[1])
