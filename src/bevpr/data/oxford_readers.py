"""Readers of the Oxford Radar RobotCar raw release (formats of the robotcar-dataset-sdk), used by
:mod:`bevpr.data.oxford`: Velodyne .bin scans, timestamp files, extrinsics, camera models with their
undistortion LUTs, Bayer demosaicing, the INS table and its conversion to our map frame. Errors name the file.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from bevpr.data.raw_utils import F_FLIP, CalibrationMismatchError, RawDataError, require_file, se3_from_xyz_rpy_batch
from bevpr.geometry.transforms import matrix_to_quat, se3_from_xyz_rpy, se3_inverse

BAYER_CODES = {  # cv2's Bayer names are shifted by one pixel from the pattern's top-left 2x2
    "rggb": cv2.COLOR_BayerBG2RGB,
    "gbrg": cv2.COLOR_BayerGR2RGB,
    "grbg": cv2.COLOR_BayerGB2RGB,
    "bggr": cv2.COLOR_BayerRG2RGB,
}
INS_COLUMNS = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
).split(",")


def read_velodyne_bin(path: str | os.PathLike) -> np.ndarray:
    """A Velodyne ``<ts>.bin`` point cloud -> (N, 4) float32 x, y, z (metres), intensity.

    The file is float32 little-endian, planar (4, N): all x, then y, z, intensity; the frame is the
    sensor's (the converter applies the extrinsic).
    """
    path = Path(path)
    require_file(path, "Velodyne point cloud")
    size = path.stat().st_size
    if size % 16:
        raise RawDataError(
            f"{path}: truncated Velodyne .bin: {size} bytes is not a multiple of 16 (4 float32 per point)"
        )
    a = np.fromfile(path, dtype="<f4")
    return np.ascontiguousarray(a.reshape(4, -1).T).astype(np.float32, copy=False)


def read_timestamps(path: str | os.PathLike) -> np.ndarray:
    """``<sensor>.timestamps`` (lines ``<utime> <chunk>``) -> (N,) int64 microseconds."""
    path = Path(path)
    require_file(path, "timestamps file")
    out = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            parts = line.split()
            if not parts:
                continue
            try:
                out.append(int(parts[0]))
            except ValueError as e:
                raise RawDataError(f"{path}: line {n}: expected '<utime> <chunk>', got {line.strip()!r}") from e
    return np.asarray(out, dtype=np.int64)


def read_extrinsic(path: str | os.PathLike) -> np.ndarray:
    """An SDK extrinsics file (one line: x y z roll pitch yaw; metres, radians) -> 4x4."""
    path = Path(path)
    require_file(path, "RobotCar extrinsics file")
    try:
        v = [float(x) for x in path.read_text().split()]
    except ValueError as e:
        raise RawDataError(f"{path}: extrinsics must be 6 numbers 'x y z roll pitch yaw'") from e
    if len(v) != 6:
        raise RawDataError(f"{path}: extrinsics must be 6 numbers 'x y z roll pitch yaw', found {len(v)}")
    return se3_from_xyz_rpy(*v)


def read_camera_model(models_dir: str | os.PathLike, model: str) -> tuple[np.ndarray, np.ndarray]:
    """``models/<model>.txt`` -> (K (3, 3) of the undistorted image, G_camera_image (4, 4))."""
    path = Path(models_dir) / f"{model}.txt"
    require_file(path, f"RobotCar camera model '{model}'")
    try:
        rows = [[float(x) for x in line.split()] for line in path.read_text().splitlines() if line.strip()]
    except ValueError as e:
        raise RawDataError(f"{path}: camera model must be numbers ('fx fy cx cy' then a 4x4 matrix)") from e
    if len(rows) != 5 or len(rows[0]) != 4 or any(len(r) != 4 for r in rows[1:]):
        raise RawDataError(f"{path}: camera model must be 5 lines: 'fx fy cx cy' then 4 rows of G_camera_image")
    fx, fy, cx, cy = rows[0]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, np.array(rows[1:])


def read_distortion_lut(path: str | os.PathLike, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """``<model>_distortion_lut.bin`` (float64, u for all pixels then v; 0-based distorted
    coordinates per undistorted pixel r * W + c) -> (map_u, map_v) float32 (H, W) for cv2.remap.

    The LUT size must match the configured raw image size of the camera (a mismatch is a
    :class:`CalibrationMismatchError` naming the file).
    """
    path = Path(path)
    require_file(path, "RobotCar distortion LUT")
    size = path.stat().st_size
    if size != 2 * width * height * 8:
        raise CalibrationMismatchError(
            f"{path}: distortion LUT has {size} bytes, a {width}x{height} camera needs {2 * width * height * 8} "
            "(image size does not match the camera model)"
        )
    lut = np.fromfile(path, dtype="<f8").reshape(2, height, width)
    return lut[0].astype(np.float32), lut[1].astype(np.float32)


def demosaic(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Single-channel uint8 Bayer mosaic (H, W) -> RGB uint8 (H, W, 3) (cv2 bilinear)."""
    if pattern not in BAYER_CODES:
        raise ValueError(f"unknown Bayer pattern '{pattern}', expected one of {sorted(BAYER_CODES)}")
    return cv2.cvtColor(raw, BAYER_CODES[pattern])


def read_ins(path: str | os.PathLike, good_status: Sequence[str] | None = ("INS_SOLUTION_GOOD",)):
    """``gps/ins.csv`` -> (timestamps (M,) int64 increasing, values (M, 6) northing, easting, down,
    roll, pitch, yaw, number of rows dropped). Rows with non-finite values, a status not in
    ``good_status`` (None: any) or a repeated timestamp are dropped."""
    path = Path(path)
    require_file(path, "INS poses (gps/ins.csv)")
    with open(path) as f:
        header = f.readline().strip().split(",")
        lines = f.read().splitlines()
    col = {h.strip(): i for i, h in enumerate(header)}
    need = ("timestamp", "ins_status", "northing", "easting", "down", "roll", "pitch", "yaw")
    missing = [c for c in need if c not in col]
    if missing:
        raise RawDataError(f"{path}: missing column(s) {missing} in the header")
    ts, vals, dropped = [], [], 0
    for _n, line in enumerate(lines, 2):
        p = line.split(",")
        if len(p) < len(header):
            if line.strip():
                dropped += 1
            continue
        if good_status is not None and p[col["ins_status"]].strip() not in good_status:
            dropped += 1
            continue
        try:
            v = [float(p[col[k]]) for k in need[2:]]
            t = int(p[col["timestamp"]])
        except ValueError:
            dropped += 1
            continue
        if not np.all(np.isfinite(v)):
            dropped += 1
            continue
        ts.append(t)
        vals.append(v)
    if not ts:
        raise RawDataError(f"{path}: no usable INS row (status {good_status})")
    ts = np.asarray(ts, np.int64)
    vals = np.asarray(vals)
    order = np.argsort(ts, kind="stable")
    ts, vals = ts[order], vals[order]
    inc = np.concatenate([[True], np.diff(ts) > 0])
    return ts[inc], vals[inc], dropped + int((~inc).sum())


def ins_to_map(values: np.ndarray, T_vehicle_ins: np.ndarray, origin_ne: Sequence[float]):
    """INS rows (M, 6) northing, easting, down, roll, pitch, yaw -> body poses in our map frame:
    positions (M, 3), quaternions (M, 4). ``origin_ne`` = (northing, easting) of the map origin."""
    v = np.array(values, dtype=np.float64).reshape(-1, 6)
    v[:, 0] -= origin_ne[0]
    v[:, 1] -= origin_ne[1]
    out = F_FLIP @ se3_from_xyz_rpy_batch(v) @ se3_inverse(T_vehicle_ins) @ F_FLIP
    return out[:, :3, 3].copy(), matrix_to_quat(out[:, :3, :3])
