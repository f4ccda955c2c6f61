"""Bring your own multi-camera (+ LiDAR) recordings into the place-dataset format.

Write your recordings in this layout (all in bevpr's conventions, DESIGN.md), then run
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
resized to ``image_size`` with K adjusted (DESIGN's pixel convention). Scans are moved into the body
frame with ``T_body_lidar`` once, at conversion. Each camera image and scan is matched to a pose
row by nearest timestamp within a tolerance (microseconds). Regions come from the ``region``
column, or from test/val discs (``regions`` in the data config, in map x, y), else every frame is
``train``. Check the result with ``python -m bevpr.data.calibration_check``.
"""

from __future__ import annotations

import csv
import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from omegaconf import DictConfig, OmegaConf

from bevpr.data.format import (
    REGIONS,
    CameraCalibration,
    PlaceDatasetError,
    RigCalibration,
    write_dataset_manifest,
    write_image,
    write_scan,
)
from bevpr.data.raw_utils import (
    CalibrationMismatchError,
    ConversionReport,
    RawDataError,
    RegionSpec,
    assign_regions,
    auto_val_center,
    convert_session,
    crop_and_resize,
    match_nearest,
    require_file,
    subsample_by_distance,
)
from bevpr.geometry.transforms import is_orthonormal

log = logging.getLogger(__name__)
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


def _frame_job(job: dict) -> dict:
    fid = job["frame_id"]
    try:
        images = {}
        for name, src in job["images"].items():
            cam = _STATE["cams"][name]
            img = cv2.imread(src, cv2.IMREAD_COLOR)
            if img is None:
                raise RawDataError(f"{src}: cannot read or decode image")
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
    except CalibrationMismatchError:
        raise
    except RawDataError as e:
        return {"frame_id": fid, "ok": False, "reason": "unreadable input", "detail": str(e)}
    for name, img in images.items():
        write_image(job["out_images"][name], img)
    if job["out_scan"] is not None:
        write_scan(job["out_scan"], pts)
    return {"frame_id": fid, "ok": True}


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
    out = Path(out_root)
    cams, T_bl = load_rig(raw / "rig.json")
    if sessions is None:
        sessions = sorted(p.parent.name for p in raw.glob("*/poses.csv"))
    if not sessions:
        raise RawDataError(f"{raw}: no session folder with a poses.csv")
    out_hw = None if image_size is None else [int(v) for v in image_size]
    calib = RigCalibration(
        tuple(
            CameraCalibration(
                c.name,
                crop_and_resize(np.zeros((c.height, c.width, 1), np.uint8), c.K, None, out_hw or (c.height, c.width))[
                    1
                ],
                (out_hw or (c.height, c.width))[1],
                (out_hw or (c.height, c.width))[0],
                c.T_body_cam,
            )
            for c in cams
        ),
        T_bl,
    )
    report = ConversionReport()
    prepared = {}
    for s in sessions:
        sd = raw / s
        ts, pos, quat, col_regions = read_poses(sd / "poses.csv")
        keep = np.ones(len(ts), bool)
        imgs = {}
        for c in cams:
            cts, names = _list(sd / c.name, IMAGE_SUFFIXES)
            m = match_nearest(ts, cts, image_tolerance_us)
            miss = keep & (m < 0)
            if miss.any():
                detail = f"{sd / c.name} (no image near {ts[np.flatnonzero(miss)[0]]})"
                report.skip(s, f"missing {c.name} image within {image_tolerance_us} us", detail, int(miss.sum()))
                if strict:
                    raise RawDataError(f"{detail}: image is missing")
            keep &= m >= 0
            imgs[c.name] = [str(sd / c.name / names[j]) if j >= 0 else "" for j in m]
        lts, lnames = _list(sd / "lidar", (".npy", ".bin"))
        with_scan = len(lts) > 0
        scans = [""] * len(ts)
        if with_scan:
            m = match_nearest(ts, lts, lidar_tolerance_us)
            miss = keep & (m < 0)
            if miss.any():
                report.skip(s, f"missing LiDAR scan within {lidar_tolerance_us} us", "", int(miss.sum()))
            keep &= m >= 0
            scans = [str(sd / "lidar" / lnames[j]) if j >= 0 else "" for j in m]
        idx = np.flatnonzero(keep)
        idx = idx[subsample_by_distance(pos[idx, :2], subsample_distance)] if subsample_distance > 0 else idx
        prepared[s] = (ts, pos, quat, col_regions, imgs, scans, idx, with_scan)
    spec = RegionSpec.from_cfg(regions) if regions else None
    if spec is not None and spec.val_center is None:
        ts, pos, _, _, _, _, idx, _ = prepared[sessions[0]]
        spec.val_center = auto_val_center(pos[idx, :2], spec)
    params = {
        "image_size": out_hw,
        "regions": None if spec is None else spec.__dict__,
        "subsample": subsample_distance,
        "tol": [image_tolerance_us, lidar_tolerance_us],
        "rig": (raw / "rig.json").read_text(),
    }
    for s in sessions:
        ts, pos, quat, col_regions, imgs, scans, idx, with_scan = prepared[s]
        if spec is not None:
            reg = assign_regions(pos[idx, :2], spec)
        elif col_regions is not None:
            reg = [col_regions[i] for i in idx]
        else:
            reg = ["train"] * len(idx)
            report.notes.append(f"{s}: no regions given, every frame is 'train'")
        frames = [
            {
                "timestamp_us": int(ts[i]),
                "position": pos[i],
                "quaternion": quat[i],
                "region": str(r),
                "job": {"images": {c.name: imgs[c.name][i] for c in cams}, "scan": scans[i]},
            }
            for i, r in zip(idx, reg)
        ]
        if not frames:
            raise RawDataError(f"{raw / s}: no convertible frame (see the skip report)")
        convert_session(
            out, s, calib, frames, _frame_job, params, report,
            image_ext=image_ext, workers=workers, overwrite=overwrite, strict=strict,
            initializer=_init_worker, initargs=(cams, out_hw, T_bl), with_scan=with_scan,
        )  # fmt: skip
    meta = {"source": "own rig", "conversion": report.to_json()}
    if spec is not None:
        meta["regions"] = {"test": {"center": list(spec.test_center), "radius": spec.test_radius},
                           "val": {"center": list(spec.val_center), "radius": spec.val_radius}}  # fmt: skip
    write_dataset_manifest(out, name, list(sessions), **meta)
    report.write(out)
    print(f"own-rig conversion report ({out}):\n{report.summary()}")
    return out


def prepare_own_rig(data_cfg, options=None, **_) -> Path:
    """``python -m bevpr.prepare data=<your config>``: :func:`convert_own_rig` from a data config with
    ``raw_root``, ``root``, ``sessions``, ``image_size`` and optionally ``regions`` and ``convert``
    (subsample_distance, image_tolerance_us, lidar_tolerance_us, image_ext, strict)."""
    cfg = OmegaConf.to_container(data_cfg, resolve=True) if isinstance(data_cfg, DictConfig) else dict(data_cfg)
    opts = OmegaConf.to_container(options, resolve=True) if isinstance(options, DictConfig) else dict(options or {})
    if not cfg.get("raw_root"):
        raise PlaceDatasetError("data.raw_root is not set (the folder with rig.json and the session folders)")
    conv = cfg.get("convert") or {}
    return convert_own_rig(
        cfg["raw_root"], cfg["root"], cfg.get("sessions"), cfg.get("image_size"), cfg.get("regions"),
        float(conv.get("subsample_distance", 0.0)), int(conv.get("image_tolerance_us", 20000)),
        int(conv.get("lidar_tolerance_us", 50000)), conv.get("image_ext", ".jpg"), cfg.get("name", "own_rig"),
        bool(opts.get("overwrite", False)), int(opts.get("workers", 1) or 1), bool(conv.get("strict", False)),
    )  # fmt: skip
