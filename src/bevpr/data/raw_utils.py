"""Shared pieces of the raw-dataset converters (NCLT, Oxford Radar RobotCar, your own rig).

Everything here is dataset-agnostic and pure numpy: timestamp matching (tolerances in
microseconds), pose interpolation (linear position, slerp rotation), distance subsampling, region
splits (test disc + buffer, validation disc + buffer carved out of the training area) and the skip
report. The conversion template is :mod:`bevpr.data.conversion`; resumable session writing is
:mod:`bevpr.data.frame_jobs`.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bevpr.data.format import PlaceDatasetError, atomic_write_text
from bevpr.geometry.transforms import slerp


class RawDataError(PlaceDatasetError):
    """A raw input file is missing or malformed; the message names the file."""


# --------------------------------------------------------------------------------------------- frames
F_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])
"""Homogeneous flip of y and z: maps a (x fwd, y right, z down) frame into (x fwd, y left, z up), and a
local NED world (x north, y east, z down) into (x north, y west, z up). It is its own inverse."""


def se3_from_xyz_rpy_batch(v: np.ndarray) -> np.ndarray:
    """(M, 6) x, y, z, roll, pitch, yaw (radians) -> (M, 4, 4) with R = Rz(yaw) Ry(pitch) Rx(roll)
    (vectorized :func:`bevpr.geometry.transforms.se3_from_xyz_rpy`)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 6)
    cr, sr = np.cos(v[:, 3]), np.sin(v[:, 3])
    cp, sp = np.cos(v[:, 4]), np.sin(v[:, 4])
    cy, sy = np.cos(v[:, 5]), np.sin(v[:, 5])
    T = np.zeros((len(v), 4, 4))
    T[:, 0, 0] = cy * cp
    T[:, 0, 1] = cy * sp * sr - sy * cr
    T[:, 0, 2] = cy * sp * cr + sy * sr
    T[:, 1, 0] = sy * cp
    T[:, 1, 1] = sy * sp * sr + cy * cr
    T[:, 1, 2] = sy * sp * cr - cy * sr
    T[:, 2, 0] = -sp
    T[:, 2, 1] = cp * sr
    T[:, 2, 2] = cp * cr
    T[:, :3, 3] = v[:, :3]
    T[:, 3, 3] = 1.0
    return T


def flip_pose(T: np.ndarray) -> np.ndarray:
    """A pose T_nedworld_nedbody (..., 4, 4) of z-down frames -> T_map_body of z-up frames (F T F)."""
    return F_FLIP @ T @ F_FLIP


# --------------------------------------------------------------------------------------------- time
def match_nearest(query_us: np.ndarray, ref_us: np.ndarray, tolerance_us: int) -> np.ndarray:
    """For each query timestamp, the index of the nearest reference timestamp, or -1 if farther than
    ``tolerance_us`` microseconds. ``ref_us`` need not be sorted. Integer arithmetic throughout."""
    query_us = np.asarray(query_us, dtype=np.int64)
    ref_us = np.asarray(ref_us, dtype=np.int64)
    if len(ref_us) == 0:
        return np.full(len(query_us), -1, dtype=np.int64)
    order = np.argsort(ref_us, kind="stable")
    srt = ref_us[order]
    pos = np.searchsorted(srt, query_us)
    lo = np.clip(pos - 1, 0, len(srt) - 1)
    hi = np.clip(pos, 0, len(srt) - 1)
    d_lo = np.abs(query_us - srt[lo])
    d_hi = np.abs(srt[hi] - query_us)
    best = np.where(d_hi < d_lo, hi, lo)
    dist = np.minimum(d_lo, d_hi)
    return np.where(dist <= int(tolerance_us), order[best], -1).astype(np.int64)


def interpolate_poses(
    ref_us: np.ndarray,
    ref_pos: np.ndarray,
    ref_quat: np.ndarray,
    query_us: np.ndarray,
    max_gap_us: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at ``query_us`` from a sorted pose track: linear in position, slerp in rotation.

    The fraction is a true division ``(t - t0) / (t1 - t0)`` (the RobotCar SDK's Python port used
    floor division and so returned the previous pose). A query is valid only if it lies inside the
    track and its two bracketing poses are at most ``max_gap_us`` apart (a query exactly on a pose
    timestamp is always valid).

    Args:
        ref_us: (M,) int64 strictly increasing microseconds.
        ref_pos: (M, 3); ref_quat: (M, 4) unit (qw, qx, qy, qz).
        query_us: (N,) int64.
    Returns:
        positions (N, 3), quaternions (N, 4) and valid (N,) bool (invalid rows hold NaN).
    """
    ref_us = np.asarray(ref_us, dtype=np.int64)
    query_us = np.asarray(query_us, dtype=np.int64)
    n = len(query_us)
    pos = np.full((n, 3), np.nan)
    quat = np.full((n, 4), np.nan)
    if len(ref_us) == 0:
        return pos, quat, np.zeros(n, bool)
    if np.any(np.diff(ref_us) <= 0):
        raise ValueError("interpolate_poses: reference timestamps must be strictly increasing")
    i1 = np.searchsorted(ref_us, query_us, side="left")  # ref_us[i1] >= t
    exact = (i1 < len(ref_us)) & (ref_us[np.clip(i1, 0, len(ref_us) - 1)] == query_us)
    inside = (i1 > 0) & (i1 < len(ref_us))
    i1c = np.clip(i1, 1, len(ref_us) - 1)
    i0c = i1c - 1
    gap = ref_us[i1c] - ref_us[i0c]
    valid = exact | (inside & (gap <= int(max_gap_us)))
    # exact hits: take the pose itself (also covers the first and last samples)
    ie = np.clip(i1, 0, len(ref_us) - 1)
    pos[exact] = ref_pos[ie[exact]]
    quat[exact] = ref_quat[ie[exact]]
    interp = valid & ~exact
    if np.any(interp):
        a, b = i0c[interp], i1c[interp]
        frac = (query_us[interp] - ref_us[a]).astype(np.float64) / (ref_us[b] - ref_us[a]).astype(np.float64)
        pos[interp] = ref_pos[a] + frac[:, None] * (ref_pos[b] - ref_pos[a])
        quat[interp] = slerp(ref_quat[a], ref_quat[b], frac)
    return pos, quat, valid


# --------------------------------------------------------------------------------------------- space
def subsample_by_distance(xy: np.ndarray, min_distance: float) -> np.ndarray:
    """Indices of the frames kept when a frame is dropped if it lies closer than ``min_distance``
    (planar metres) to the previously kept one. The first frame is always kept."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) == 0:
        return np.zeros(0, dtype=np.int64)
    keep = [0]
    last = xy[0]
    d2 = float(min_distance) ** 2
    for i in range(1, len(xy)):
        dx = xy[i, 0] - last[0]
        dy = xy[i, 1] - last[1]
        if dx * dx + dy * dy >= d2:
            keep.append(i)
            last = xy[i]
    return np.asarray(keep, dtype=np.int64)


@dataclass
class RegionSpec:
    """Disjoint regions, in the dataset's native planar coordinates (metres).

    test: |p - test_center| < test_radius; buffer: < test_radius + test_buffer; val:
    |p - val_center| < val_radius (outside the test disc and its buffer); buffer: < val_radius +
    val_buffer; everything else is train. ``val_center=None`` chooses it automatically (see
    :func:`auto_val_center`).
    """

    test_center: tuple[float, float]
    test_radius: float
    test_buffer: float
    val_center: tuple[float, float] | None
    val_radius: float
    val_buffer: float

    @classmethod
    def from_cfg(cls, cfg) -> RegionSpec:
        t, v = cfg["test"], cfg["val"]
        vc = v.get("center")
        return cls(
            test_center=(float(t["center"][0]), float(t["center"][1])),
            test_radius=float(t["radius"]),
            test_buffer=float(t["buffer"]),
            val_center=None if vc in (None, "auto") else (float(vc[0]), float(vc[1])),
            val_radius=float(v["radius"]),
            val_buffer=float(v["buffer"]),
        )


def auto_val_center(xy: np.ndarray, spec: RegionSpec) -> tuple[float, float]:
    """A validation centre inside the training area, chosen deterministically from a trajectory.

    Candidates are the trajectory points whose whole validation disc plus its buffer stays clear of
    the test disc plus its buffer (distance to the test centre >= test_radius + test_buffer +
    val_radius + val_buffer). Among them, the one with the most trajectory points within
    ``val_radius`` (ties: the earliest) is chosen, so the validation region is well populated.
    """
    xy = np.asarray(xy, dtype=np.float64)
    c = np.asarray(spec.test_center)
    clear = spec.test_radius + spec.test_buffer + spec.val_radius + spec.val_buffer
    cand = np.flatnonzero(np.linalg.norm(xy - c, axis=1) >= clear)
    if len(cand) == 0:
        raise PlaceDatasetError(
            "cannot place the validation region automatically: no trajectory point lies at least "
            f"{clear:.0f} m from the test centre; set the validation centre in the data config"
        )
    sub = cand[:: max(1, len(cand) // 400)]  # bounded cost on long trajectories
    stride = max(1, len(xy) // 20000)
    pts = xy[::stride]
    counts = [int(np.sum(np.linalg.norm(pts - xy[i], axis=1) < spec.val_radius)) for i in sub]
    best = sub[int(np.argmax(counts))]
    return float(xy[best, 0]), float(xy[best, 1])


def assign_regions(xy: np.ndarray, spec: RegionSpec) -> np.ndarray:
    """(N, 2) native planar positions -> (N,) region names (train / val / test / buffer)."""
    xy = np.asarray(xy, dtype=np.float64)
    if spec.val_center is None:
        raise ValueError("assign_regions: resolve the validation centre first (auto_val_center)")
    dt = np.linalg.norm(xy - np.asarray(spec.test_center), axis=1)
    dv = np.linalg.norm(xy - np.asarray(spec.val_center), axis=1)
    out = np.full(len(xy), "train", dtype=object)
    out[dv < spec.val_radius + spec.val_buffer] = "buffer"
    out[dv < spec.val_radius] = "val"
    out[dt < spec.test_radius + spec.test_buffer] = "buffer"
    out[dt < spec.test_radius] = "test"
    return out.astype(str)


# --------------------------------------------------------------------------------------------- report
@dataclass
class ConversionReport:
    """Counts of what a conversion skipped, and why, with a few example files per reason."""

    skipped: Counter = field(default_factory=Counter)
    examples: dict[str, list[str]] = field(default_factory=dict)
    counts: dict[str, dict[str, int]] = field(default_factory=dict)  # session -> {written, resumed, region:...}
    notes: list[str] = field(default_factory=list)
    max_examples: int = 5

    def skip(self, session: str, reason: str, detail: str = "", n: int = 1) -> None:
        key = f"{session}: {reason}"
        self.skipped[key] += n
        if detail:
            ex = self.examples.setdefault(key, [])
            if len(ex) < self.max_examples:
                ex.append(detail)

    def count(self, session: str, key: str, n: int = 1) -> None:
        d = self.counts.setdefault(session, {})
        d[key] = d.get(key, 0) + n

    def to_json(self) -> dict:
        return {
            "skipped": dict(self.skipped),
            "examples": self.examples,
            "counts": self.counts,
            "notes": self.notes,
        }

    def summary(self) -> str:
        lines = []
        for s, d in self.counts.items():
            lines.append(f"  {s}: " + ", ".join(f"{k}={v}" for k, v in sorted(d.items())))
        if self.skipped:
            lines.append("  skipped:")
            for k, v in sorted(self.skipped.items()):
                ex = self.examples.get(k, [])
                lines.append(f"    {k}: {v}" + (f"  (e.g. {'; '.join(ex[:2])})" if ex else ""))
        else:
            lines.append("  skipped: nothing")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def write(self, root: Path) -> Path:
        p = Path(root) / "conversion_report.json"
        atomic_write_text(p, json.dumps(self.to_json(), indent=1))
        return p


# --------------------------------------------------------------------------------------------- misc
def require_file(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise RawDataError(f"{path}: {what} is missing")
    return path


def read_numeric_csv(path: Path, ncols: int | Sequence[int], what: str, delimiter: str = ",") -> np.ndarray:
    """A headerless numeric CSV -> float64 (rows, ncols); clear errors naming the file."""
    require_file(path, what)
    try:
        a = np.loadtxt(path, delimiter=delimiter, ndmin=2, dtype=np.float64)
    except ValueError as e:
        raise RawDataError(f"{path}: cannot parse {what} ({e})") from e
    allowed = (ncols,) if isinstance(ncols, int) else tuple(ncols)
    if a.shape[1] not in allowed:
        raise RawDataError(f"{path}: {what} must have {ncols} columns, found {a.shape[1]}")
    return a


def crop_and_resize(image: np.ndarray, K: np.ndarray, crop_xywh: Sequence[int] | None, out_hw: Sequence[int]):
    """Crop (x0, y0, w, h) then resize to (H, W) = ``out_hw``; returns (image, K) with K adjusted per
    the pixel convention of docs/design.md (crop: c -= x0; resize by s: c' = s (c + 0.5) - 0.5, f' = s f)."""
    import cv2

    from bevpr.geometry.camera import crop_intrinsics, resize_intrinsics

    h_img, w_img = image.shape[:2]
    if crop_xywh is not None:
        x0, y0, w, h = (int(v) for v in crop_xywh)
        if x0 < 0 or y0 < 0 or x0 + w > w_img or y0 + h > h_img or w <= 0 or h <= 0:
            raise ValueError(f"crop {list(crop_xywh)} (x0, y0, w, h) does not fit an image of {w_img}x{h_img}")
        image = image[y0 : y0 + h, x0 : x0 + w]
        K = crop_intrinsics(K, x0, y0)
    H, W = int(out_hw[0]), int(out_hw[1])
    h_img, w_img = image.shape[:2]
    if (h_img, w_img) != (H, W):
        sx, sy = W / w_img, H / h_img
        interp = cv2.INTER_AREA if (sx < 1 and sy < 1) else cv2.INTER_LINEAR
        image = cv2.resize(image, (W, H), interpolation=interp)
        K = resize_intrinsics(K, sx, sy)
    return np.ascontiguousarray(image), K


class CalibrationMismatchError(RawDataError):
    """The raw data contradicts its calibration (e.g. image size vs camera model): a hard error."""
