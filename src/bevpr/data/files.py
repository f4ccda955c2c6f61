"""Files of the place-dataset format (:mod:`bevpr.data.format`): atomic writes, images and scans.

Every write goes to a temporary file in the target folder and is renamed into place, so a reader never sees
a half-written file. Readers check what they read and name the file in their errors.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from bevpr.errors import PlaceDatasetError


# --------------------------------------------------------------------------------------------- atomic io
def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path: str | os.PathLike, missing: str, error: type[Exception] = PlaceDatasetError):
    """The parsed JSON of ``path``; ``error("<path>: <missing>")`` when the file is absent and
    ``error("<path>: not valid JSON (...)")`` when it does not parse."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON ({e})") from e


def encode_image(image: np.ndarray, ext: str) -> bytes:
    """RGB uint8 (H, W, 3) -> encoded PNG/JPEG bytes."""
    ok, buf = cv2.imencode(ext, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise PlaceDatasetError(f"could not encode image as {ext}")
    return buf.tobytes()


def write_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Atomically write an RGB uint8 (H, W, 3) image; format from the suffix (.png, .jpg)."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise PlaceDatasetError(f"{path}: expected an RGB uint8 (H, W, 3) image, got {image.dtype} {image.shape}")
    atomic_write_bytes(path, encode_image(image, Path(path).suffix.lower()))


def write_scan(path: str | os.PathLike, points: np.ndarray) -> None:
    """Atomically write a scan, float32 (N, 4) x, y, z, intensity in the body frame, as .npy."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 4:
        raise PlaceDatasetError(f"{path}: a scan must be (N, 4) x, y, z, intensity, got shape {points.shape}")
    buf = io.BytesIO()
    np.save(buf, points.astype(np.float32, copy=False), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def read_image(path: str | os.PathLike, expected_wh: tuple[int, int] | None = None, camera: str = "") -> np.ndarray:
    """Read an image as RGB uint8 (H, W, 3); check its size against the calibration when given."""
    path = Path(path)
    if not path.is_file():
        raise PlaceDatasetError(f"{path}: image file is missing" + (f" (camera '{camera}')" if camera else ""))
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise PlaceDatasetError(f"{path}: cannot decode image")
    if expected_wh is not None and (img.shape[1], img.shape[0]) != tuple(expected_wh):
        raise PlaceDatasetError(
            f"{path}: image is {img.shape[1]}x{img.shape[0]} (width x height) but the calibration of camera "
            f"'{camera}' says width={expected_wh[0]}, height={expected_wh[1]}"
        )
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_scan(path: str | os.PathLike) -> np.ndarray:
    """Read a scan -> float32 (N, 4) x, y, z, intensity in the body frame."""
    path = Path(path)
    if not path.is_file():
        raise PlaceDatasetError(f"{path}: scan file is missing")
    try:
        pts = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any decoding failure is a data error
        raise PlaceDatasetError(f"{path}: cannot read scan ({e})") from e
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise PlaceDatasetError(f"{path}: scan must be (N, 4) x, y, z, intensity, got shape {pts.shape}")
    return pts.astype(np.float32, copy=False)
