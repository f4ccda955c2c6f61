"""Pure functions that prepare a LiDAR scan for the model (numpy in, numpy out; no torch).

The data pipeline calls them per sample, in this order::

    pts = sanitize_points(scan)                      # drop rows with NaN / inf (documented handling)
    pts = subsample_points(pts, max_points, rng)     # seeded random subset when over the cap
    points, valid = pad_points(pts, max_points)      # fixed size (P, 4) + mask (P,) for collation

Handling of bad input (documented, tested in tests/unit/test_lidar_points.py):

- **Empty scan** (0 points, or none left after sanitizing): allowed. ``pad_points`` returns an all-False
  mask; the LiDAR encoders then produce an empty (all-zero before their convolutions) polar BEV. A
  place is still described by its images; a sensor dropout does not crash training.
- **NaN or infinite coordinates / intensity**: those rows are dropped (``sanitize_points``). The
  encoders additionally mask any non-finite point they are given, so a NaN never reaches a weight.
- **More points than the cap**: a uniformly random subset without replacement, drawn from the given
  generator (seeded by the caller, e.g. from the data seed and the frame index), returned in the
  original order. Never a truncation to the first points (a scan is ordered by laser / azimuth, so the
  first N points would be one side of the vehicle).
- A wrongly shaped array raises ``ValueError`` naming the shape.

This module is a leaf: it imports only numpy, so the data layer may call it without pulling in models.
"""

from __future__ import annotations

import numpy as np

POINT_DIMS = 4  # x, y, z, intensity (body frame, metres)


def _check(points: np.ndarray, where: str) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != POINT_DIMS:
        raise ValueError(f"{where}: a scan must be (N, {POINT_DIMS}) x, y, z, intensity, got shape {points.shape}")
    return points


def sanitize_points(points: np.ndarray) -> np.ndarray:
    """Drop the rows of an (N, 4) scan that contain NaN or +-inf; returns float32 (M, 4), M <= N."""
    points = _check(points, "sanitize_points")
    finite = np.isfinite(points).all(axis=1)
    out = points if finite.all() else points[finite]
    return np.ascontiguousarray(out, dtype=np.float32)


def subsample_points(points: np.ndarray, max_points: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """At most ``max_points`` rows of ``points``: a seeded uniform random subset (no replacement),
    in the original order. Returns the input unchanged when it is not over the cap.

    Args:
        points: (N, 4).
        max_points: the cap (> 0).
        rng: a numpy Generator, or an int seed (the same seed gives the same subset), or None (fresh).
    """
    points = _check(points, "subsample_points")
    if max_points <= 0:
        raise ValueError(f"subsample_points: max_points must be positive, got {max_points}")
    n = points.shape[0]
    if n <= max_points:
        return points
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    keep = np.sort(rng.choice(n, size=max_points, replace=False))
    return points[keep]


def pad_points(points: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pad (or refuse to truncate) to a fixed (max_points, 4) array plus a validity mask.

    Raises ValueError when there are more than ``max_points`` points: call :func:`subsample_points`
    first (silently cutting the tail is the release's bug this module exists to avoid).
    Returns (float32 (max_points, 4), bool (max_points,)).
    """
    points = _check(points, "pad_points")
    n = points.shape[0]
    if n > max_points:
        raise ValueError(f"pad_points: {n} points exceed max_points={max_points}; subsample_points first")
    out = np.zeros((max_points, POINT_DIMS), dtype=np.float32)
    out[:n] = points
    valid = np.zeros(max_points, dtype=bool)
    valid[:n] = True
    return out, valid


def prepare_points(
    points: np.ndarray, max_points: int, rng: np.random.Generator | int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """sanitize -> subsample -> pad in one call: (float32 (max_points, 4), bool (max_points,))."""
    return pad_points(subsample_points(sanitize_points(points), max_points, rng), max_points)


def frame_seed(seed: int, index: int, epoch: int = 0) -> np.random.Generator:
    """A generator seeded from (data seed, frame index, epoch): reproducible, different per frame."""
    return np.random.default_rng([int(seed), int(index), int(epoch)])
