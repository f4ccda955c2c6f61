"""Rig calibration of the place-dataset format: cameras (K, image size, ``T_body_cam``) and ``T_body_lidar``.

``<session>/calibration.json`` holds ``{"cameras": [{"name", "K", "width", "height", "T_body_cam"}],
"T_body_lidar"}``; K is for the stored images with the pixel convention of docs/design.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bevpr.data.files import read_json
from bevpr.errors import PlaceDatasetError
from bevpr.geometry.transforms import is_orthonormal


# --------------------------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class CameraCalibration:
    """One pinhole camera: K (3, 3) for the stored images, their size, and ``T_body_cam`` (4, 4)."""

    name: str
    K: np.ndarray
    width: int
    height: int
    T_body_cam: np.ndarray

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "K": np.asarray(self.K, dtype=float).tolist(),
            "width": int(self.width),
            "height": int(self.height),
            "T_body_cam": np.asarray(self.T_body_cam, dtype=float).tolist(),
        }


@dataclass(frozen=True)
class RigCalibration:
    """A session's rig: cameras in a fixed order, and ``T_body_lidar`` (provenance; never re-applied)."""

    cameras: tuple[CameraCalibration, ...]
    T_body_lidar: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> CameraCalibration:
        for c in self.cameras:
            if c.name == name:
                return c
        raise PlaceDatasetError(f"unknown camera name '{name}'; the rig has {self.camera_names}")

    def intrinsics(self) -> np.ndarray:
        """(V, 3, 3) float32."""
        return np.stack([c.K for c in self.cameras]).astype(np.float32)

    def extrinsics(self) -> np.ndarray:
        """(V, 4, 4) float32 ``T_body_cam``."""
        return np.stack([c.T_body_cam for c in self.cameras]).astype(np.float32)

    def to_json(self) -> dict:
        return {
            "cameras": [c.to_json() for c in self.cameras],
            "T_body_lidar": np.asarray(self.T_body_lidar, dtype=float).tolist(),
        }


def _matrix(value, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PlaceDatasetError(f"{where}: expected a {shape[0]}x{shape[1]} matrix of numbers") from e
    if m.shape != shape:
        raise PlaceDatasetError(f"{where}: expected shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise PlaceDatasetError(f"{where}: contains non-finite values")
    return m


def _check_rigid(T: np.ndarray, where: str) -> None:
    if not is_orthonormal(T[:3, :3]):
        raise PlaceDatasetError(f"{where}: rotation part is not orthonormal (R^T R != I or det != 1)")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise PlaceDatasetError(f"{where}: last row must be [0, 0, 0, 1]")


def calibration_from_json(data: dict, source: str = "calibration") -> RigCalibration:
    """Parse and validate a calibration dict (see module docstring); errors name ``source`` and the field."""
    if not isinstance(data, dict) or "cameras" not in data:
        raise PlaceDatasetError(f"{source}: missing field 'cameras'")
    cams = []
    seen = set()
    for i, c in enumerate(data["cameras"]):
        for key in ("name", "K", "width", "height", "T_body_cam"):
            if key not in c:
                raise PlaceDatasetError(f"{source}: cameras[{i}] is missing field '{key}'")
        name = str(c["name"])
        if name in seen:
            raise PlaceDatasetError(f"{source}: duplicate camera name '{name}'")
        seen.add(name)
        K = _matrix(c["K"], (3, 3), f"{source}: cameras[{i}] ('{name}').K")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise PlaceDatasetError(f"{source}: cameras[{i}] ('{name}').K must have positive focal lengths")
        T = _matrix(c["T_body_cam"], (4, 4), f"{source}: cameras[{i}] ('{name}').T_body_cam")
        _check_rigid(T, f"{source}: cameras[{i}] ('{name}').T_body_cam")
        w, h = int(c["width"]), int(c["height"])
        if w <= 0 or h <= 0:
            raise PlaceDatasetError(f"{source}: cameras[{i}] ('{name}') width/height must be positive")
        cams.append(CameraCalibration(name, K, w, h, T))
    T_lidar = _matrix(data.get("T_body_lidar", np.eye(4).tolist()), (4, 4), f"{source}: T_body_lidar")
    _check_rigid(T_lidar, f"{source}: T_body_lidar")
    return RigCalibration(tuple(cams), T_lidar)


def read_calibration(path: str | os.PathLike) -> RigCalibration:
    data = read_json(path, "calibration file is missing")
    return calibration_from_json(data, str(Path(path)))
