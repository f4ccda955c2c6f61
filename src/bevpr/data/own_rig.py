"""Bring your own multi-camera (+ LiDAR) recordings into the place-dataset format.

Write your recordings in this layout (all in bevpr's conventions, docs/design.md), then run
``python -m bevpr.prepare data=my_rig`` with a data config whose ``prepare._target_`` is
:func:`prepare_own_rig` (template in docs/datasets.md), or call :func:`convert_own_rig`::

    <raw>/rig.json
        {"cameras": [{"name": "front", "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                      "width": 1280, "height": 720,
                      "distortion": [k1, k2, p1, p2, k3],      # optional, OpenCV pinhole model
                      "fisheye": false,                         # optional: OpenCV fisheye model, 4 coefficients
                      "T_body_cam": [[...4x4...]]},             # camera (OpenCV: x right, y down, z forward) -> body
                     ...],
         "T_body_lidar": [[...4x4...]]}                         # optional (default identity); LiDAR -> body
    <raw>/<session>/poses.csv          header ``timestamp_us,x,y,z,qw,qx,qy,qz[,region]``: T_map_body per
                                       frame (map: any metric z-up frame; body: x forward, y left, z up)
    <raw>/<session>/<camera>/<timestamp_us>.png|.jpg    one image per camera and frame
    <raw>/<session>/lidar/<timestamp_us>.npy|.bin       optional: float32 (N, 4) x, y, z, intensity in the
                                                        LiDAR frame (.bin: interleaved float32, no header)

Conventions: ``K`` is for the stored images with integer pixel coordinates at pixel centres (OpenCV's
convention). Images with ``distortion`` are undistorted to the same ``K``; every image may then be
resized to ``image_size`` with K adjusted (the pixel convention of docs/design.md). Scans are moved into the body
frame with ``T_body_lidar`` once, at conversion. Each camera image and scan is matched to a pose
row by nearest timestamp within a tolerance (microseconds). Regions come from the ``region``
column, or from test/val discs (``regions`` in the data config, in map x, y), else every frame is
``train``. Check the result with ``python -m bevpr.data.calibration_check``.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bevpr.data.conversion import (
    Candidates,
    ConversionOptions,
    Converter,
    as_dict,
    run_conversion,
)
from bevpr.data.format import REGIONS, CameraCalibration, PlaceDatasetError, RigCalibration
from bevpr.data.frame_jobs import read_raw_image, run_frame
from bevpr.data.raw_utils import (
    CalibrationMismatchError,
    ConversionReport,
    RawDataError,
    crop_and_resize,
    match_nearest,
    require_file,
)
from bevpr.geometry.transforms import is_orthonormal

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
POSE_COLUMNS = ("timestamp_us", "x", "y", "z", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class OwnCamera:
    """One camera of your rig: K of the stored images, their size, optional distortion, T_body_cam."""

    name: str
    K: np.ndarray
    width: int
    height: int
    T_body_cam: np.ndarray
    distortion: np.ndarray | None = None
    fisheye: bool = False


def load_rig(path: str | os.PathLike) -> tuple[list[OwnCamera], np.ndarray]:
    """``rig.json`` -> (cameras, T_body_lidar); validates shapes and rigid transforms."""
    path = Path(path)
    require_file(path, "rig description (rig.json)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise RawDataError(f"{path}: not valid JSON ({e})") from e
    cams = []
    for i, c in enumerate(d.get("cameras") or []):
        where = f"{path}: cameras[{i}]"
        for k in ("name", "K", "width", "height", "T_body_cam"):
            if k not in c:
                raise RawDataError(f"{where} is missing '{k}'")
        K = np.asarray(c["K"], float)
        T = np.asarray(c["T_body_cam"], float)
        if K.shape != (3, 3) or T.shape != (4, 4) or not is_orthonormal(T[:3, :3]):
            raise RawDataError(f"{where}: K must be 3x3 and T_body_cam a rigid 4x4 transform")
        dist = c.get("distortion")
        cams.append(
            OwnCamera(
                str(c["name"]), K, int(c["width"]), int(c["height"]), T,
                None if dist is None else np.asarray(dist, float), bool(c.get("fisheye", False)),
            )
        )  # fmt: skip
    if not cams:
        raise RawDataError(f"{path}: no cameras")
    T_bl = np.asarray(d.get("T_body_lidar", np.eye(4).tolist()), float)
    if T_bl.shape != (4, 4) or not is_orthonormal(T_bl[:3, :3]):
        raise RawDataError(f"{path}: T_body_lidar must be a rigid 4x4 transform")
    return cams, T_bl


def read_poses(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str] | None]:
    """``poses.csv`` -> (timestamps int64, positions (N, 3), unit quaternions (N, 4), regions or None)."""
    require_file(path, "poses table (poses.csv)")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise RawDataError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in POSE_COLUMNS if c not in header]
    if missing:
        raise RawDataError(f"{path}: missing column(s) {missing}; expected {','.join(POSE_COLUMNS)}[,region]")
    col = {h: i for i, h in enumerate(header)}
    ts, vals, regions = [], [], []
    for n, r in enumerate(rows[1:], 2):
        if not r:
            continue
        try:
            ts.append(int(r[col["timestamp_us"]]))
            v = [float(r[col[k]]) for k in POSE_COLUMNS[1:]]
        except (ValueError, IndexError) as e:
            raise RawDataError(f"{path}: line {n}: {e}") from e
        if not np.all(np.isfinite(v)):
            raise RawDataError(f"{path}: line {n}: non-finite pose")
        q = np.asarray(v[3:])
        if abs(np.linalg.norm(q) - 1) > 1e-3:
            raise RawDataError(f"{path}: line {n}: quaternion qw, qx, qy, qz is not unit norm")
        vals.append(v)
        if "region" in col:
            reg = r[col["region"]].strip()
            if reg not in REGIONS:
                raise RawDataError(f"{path}: line {n}: region '{reg}' not in {REGIONS}")
            regions.append(reg)
    a = np.asarray(vals, float).reshape(-1, 7)
    ts = np.asarray(ts, np.int64)
    if np.any(np.diff(ts) <= 0):
        raise RawDataError(f"{path}: timestamps must be strictly increasing")
    q = a[:, 3:] / np.linalg.norm(a[:, 3:], axis=1, keepdims=True)
    return ts, a[:, :3], q, (regions if "region" in col else None)


def read_own_scan(path: str | os.PathLike) -> np.ndarray:
    """A scan of your LiDAR: .npy (N, >=4) or .bin interleaved float32 x, y, z, intensity -> (N, 4) float32."""
    path = Path(path)
    require_file(path, "LiDAR scan")
    if path.suffix == ".npy":
        a = np.load(path, allow_pickle=False)
        if a.ndim != 2 or a.shape[1] < 3:
            raise RawDataError(f"{path}: scan must be (N, 3+) x, y, z[, intensity], got {a.shape}")
        if a.shape[1] == 3:
            a = np.c_[a, np.zeros(len(a))]
        return a[:, :4].astype(np.float32)
    size = path.stat().st_size
    if size % 16:
        raise RawDataError(f"{path}: truncated scan: {size} bytes is not a multiple of 16 (4 float32 per point)")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def undistort(img: np.ndarray, cam: OwnCamera) -> np.ndarray:
    """Undistort to the same K (no distortion coefficients: unchanged)."""
    if cam.distortion is None or not np.any(cam.distortion):
        return img
    if cam.fisheye:
        return cv2.fisheye.undistortImage(img, cam.K, cam.distortion[:4], Knew=cam.K)
    return cv2.undistort(img, cam.K, cam.distortion, None, cam.K)


_STATE: dict = {}


def _init_worker(cams: list, out_hw, T_body_lidar) -> None:
    _STATE.update(cams={c.name: c for c in cams}, out_hw=out_hw, T_bl=np.asarray(T_body_lidar))


def _load_frame(job: dict) -> tuple[dict, np.ndarray | None]:
    """One frame's undistorted, resized images {camera: RGB} and scan (N, 4) in the body frame or None."""
    images = {}
    for name, src in job["images"].items():
        cam = _STATE["cams"][name]
        img = read_raw_image(src, cv2.IMREAD_COLOR)
        if img.shape[:2] != (cam.height, cam.width):
            raise CalibrationMismatchError(
                f"{src}: image is {img.shape[1]}x{img.shape[0]} but rig.json says camera '{name}' is "
                f"{cam.width}x{cam.height}"
            )
        img = undistort(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), cam)
        images[name] = crop_and_resize(img, cam.K, None, _STATE["out_hw"] or (cam.height, cam.width))[0]
    pts = None
    if job.get("scan"):
        p = read_own_scan(job["scan"])
        T = _STATE["T_bl"]
        pts = np.c_[p[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3], p[:, 3]].astype(np.float32)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
    return images, pts


def _frame_job(job: dict) -> dict:
    return run_frame(job, _load_frame)


def _list(d: Path, suffixes: Sequence[str]) -> tuple[np.ndarray, list[str]]:
    if not d.is_dir():
        return np.zeros(0, np.int64), []
    names = sorted(
        e.name for e in os.scandir(d) if Path(e.name).suffix.lower() in suffixes and Path(e.name).stem.isdigit()
    )
    return np.array([int(Path(n).stem) for n in names], np.int64), names


def convert_own_rig(
    raw_root: str | os.PathLike,
    out_root: str | os.PathLike,
    sessions: Sequence[str] | None = None,
    image_size: Sequence[int] | None = None,
    regions: dict | None = None,
    subsample_distance: float = 0.0,
    image_tolerance_us: int = 20000,
    lidar_tolerance_us: int = 50000,
    image_ext: str = ".jpg",
    name: str = "own_rig",
    overwrite: bool = False,
    workers: int = 1,
    strict: bool = False,
) -> Path:
    """Convert recordings in the layout of this module's docstring; returns the dataset root.

    Args:
        sessions: subfolders of ``raw_root`` to convert (default: every folder with a poses.csv).
        image_size: (H, W) of the written images (all cameras); None keeps each camera's size.
        regions: {"test": {center, radius, buffer}, "val": {center|"auto", radius, buffer}} in map
            x, y metres; None: the poses.csv ``region`` column, else every frame is ``train``.
        subsample_distance: metres; a frame closer than this to the last kept one is skipped.
    """
    raw = Path(raw_root)
    cams, T_bl = load_rig(raw / "rig.json")
    if sessions is None:
        sessions = sorted(p.parent.name for p in raw.glob("*/poses.csv"))
    if not sessions:
        raise RawDataError(f"{raw}: no session folder with a poses.csv")
    out_hw = None if image_size is None else [int(v) for v in image_size]
    calib = RigCalibration(tuple(_converted_camera(c, out_hw) for c in cams), T_bl)
    tolerances = (int(image_tolerance_us), int(lidar_tolerance_us))
    converter = Converter(
        source="own rig",
        raw=raw,
        calibration=calib,
        candidates=lambda s, report: _candidates(raw / s, cams, tolerances, strict, report),
        frame_job=_frame_job,
        params={
            "image_size": out_hw,
            "subsample": subsample_distance,
            "tol": list(tolerances),
            "rig": (raw / "rig.json").read_text(),
        },
        initializer=_init_worker,
        initargs=(cams, out_hw, T_bl),
    )
    options = ConversionOptions(
        subsample_distance=float(subsample_distance),
        image_ext=image_ext,
        workers=int(workers),
        overwrite=bool(overwrite),
        strict=bool(strict),
    )
    return run_conversion(converter, out_root, name, sessions, regions or None, options)


def _converted_camera(c: OwnCamera, out_hw) -> CameraCalibration:
    """The calibration of camera ``c``'s converted images (undistorted to the same K, then resized)."""
    hw = out_hw or (c.height, c.width)
    K = crop_and_resize(np.zeros((c.height, c.width, 1), np.uint8), c.K, None, hw)[1]
    return CameraCalibration(c.name, K, int(hw[1]), int(hw[0]), c.T_body_cam)


def _candidates(sd: Path, cams: list[OwnCamera], tolerances, strict: bool, report: ConversionReport) -> Candidates:
    """Poses with an image of every camera (and a scan, when the session has a lidar/ folder)."""
    s = sd.name
    image_tol, lidar_tol = tolerances
    ts, pos, quat, col_regions = read_poses(sd / "poses.csv")
    keep = np.ones(len(ts), bool)
    imgs = {}
    for c in cams:
        cts, names = _list(sd / c.name, IMAGE_SUFFIXES)
        m = match_nearest(ts, cts, image_tol)
        miss = keep & (m < 0)
        if miss.any():
            detail = f"{sd / c.name} (no image near {ts[np.flatnonzero(miss)[0]]})"
            report.skip(s, f"missing {c.name} image within {image_tol} us", detail, int(miss.sum()))
            if strict:
                raise RawDataError(f"{detail}: image is missing")
        keep &= m >= 0
        imgs[c.name] = [str(sd / c.name / names[j]) if j >= 0 else "" for j in m]
    lts, lnames = _list(sd / "lidar", (".npy", ".bin"))
    scans = [""] * len(ts)
    if len(lts):
        m = match_nearest(ts, lts, lidar_tol)
        miss = keep & (m < 0)
        if miss.any():
            report.skip(s, f"missing LiDAR scan within {lidar_tol} us", "", int(miss.sum()))
        keep &= m >= 0
        scans = [str(sd / "lidar" / lnames[j]) if j >= 0 else "" for j in m]
    idx = np.flatnonzero(keep)
    return Candidates(
        timestamp_us=ts[idx],
        position=pos[idx],
        quaternion=quat[idx],
        job=lambda i: {"images": {c.name: imgs[c.name][idx[i]] for c in cams}, "scan": scans[idx[i]]},
        regions=None if col_regions is None else [col_regions[i] for i in idx],
        with_scan=len(lts) > 0,
    )


def prepare_own_rig(data_cfg, options=None, **_) -> Path:
    """``python -m bevpr.prepare data=<your config>``: :func:`convert_own_rig` from a data config with
    ``raw_root``, ``root``, ``sessions``, ``image_size`` and optionally ``regions`` and ``convert``
    (subsample_distance, image_tolerance_us, lidar_tolerance_us, image_ext, strict)."""
    cfg, opts = as_dict(data_cfg), as_dict(options)
    if not cfg.get("raw_root"):
        raise PlaceDatasetError("data.raw_root is not set (the folder with rig.json and the session folders)")
    conv = cfg.get("convert") or {}
    return convert_own_rig(
        cfg["raw_root"], cfg["root"], cfg.get("sessions"), cfg.get("image_size"), cfg.get("regions"),
        float(conv.get("subsample_distance", 0.0)), int(conv.get("image_tolerance_us", 20000)),
        int(conv.get("lidar_tolerance_us", 50000)), conv.get("image_ext", ".jpg"), cfg.get("name", "own_rig"),
        bool(opts.get("overwrite", False)), int(opts.get("workers", 1) or 1), bool(conv.get("strict", False)),
    )  # fmt: skip
