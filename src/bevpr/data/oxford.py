"""Oxford Radar RobotCar -> place dataset.

Raw layout expected under ``data.raw_root`` (docs/datasets.md)::

    <raw>/<session>-radar-oxford-10k/
        stereo.timestamps  stereo/centre/<ts>.png          Bayer gbrg, 1280x960
        mono_left.timestamps  mono_left/<ts>.png            Bayer rggb, 1024x1024 (also mono_right, mono_rear)
        velodyne_left.timestamps  velodyne_left/<ts>.bin    float32 planar x..., y..., z..., i...
        velodyne_right.timestamps velodyne_right/<ts>.bin
        gps/ins.csv
    <raw>/models/<model>.txt, <model>_distortion_lut.bin    (robotcar-dataset-sdk: models/)
    <raw>/extrinsics/<sensor>.txt                            (robotcar-dataset-sdk: extrinsics/)

Conventions (DESIGN.md; all decisions here):

- The vehicle frame is the stereo camera frame, x forward, y right, z down; ours is z-up:
  ``T_body_vehicle = F = diag(1, -1, -1, 1)``. INS poses are a UTM/NED world (northing, easting,
  down) with R = Rz(yaw) Ry(pitch) Rx(roll): ``T_world_vehicle = SE3(ins row) inv(SE3(ins.txt))`` and
  ``T_map_body = F shift(T_world_vehicle) F`` with the map origin at ``map_origin`` (northing,
  easting; default the test centre, so positions stay small in float32): map x = northing - N0,
  y = -(easting - E0), z = -down. Regions are configured in (northing, easting).
- Extrinsic files: x y z roll pitch yaw (metres, radians), SE3 = [Rz Ry Rx | t]. LiDAR and INS
  files map sensor points into the vehicle frame; camera files are G_camera_vehicle (vehicle ->
  the camera's x-forward frame). With the model's G_camera_image (optical -> x-forward camera):
  ``T_body_cam = F inv(G_camera_vehicle) G_camera_image``.
- Images: Bayer demosaic with cv2 (stereo gbrg, mono rggb), LUT undistortion (for each undistorted
  pixel the distorted (u, v), 0-based), after which the model's fx, fy, cx, cy hold (taken as
  0-based pixel centres, DESIGN's convention); then a crop (x0, y0, w, h) and a resize to
  ``image_size``, K adjusted at each step for every camera with its own factors (the release gave
  mono_right and mono_rear the stereo factors).
- Scans: anchored on velodyne_left; the nearest velodyne_right scan is moved into the body frame at
  the left scan's time using the interpolated poses (inv(T_map_body(t_l)) T_map_body(t_r)), then
  both are concatenated. ``T_body_lidar`` records the left sensor (provenance).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from bevpr.data.conversion import (
    Candidates,
    Converter,
    as_dict,
    options_from_config,
    raw_root,
    read_raw_image,
    run_conversion,
    run_frame,
)
from bevpr.data.format import CameraCalibration, RigCalibration
from bevpr.data.raw_utils import (
    F_FLIP,
    CalibrationMismatchError,
    ConversionReport,
    RawDataError,
    RegionSpec,
    crop_and_resize,
    interpolate_poses,
    match_nearest,
    require_file,
    se3_from_xyz_rpy_batch,
)
from bevpr.geometry.transforms import matrix_to_quat, quat_to_matrix, se3_from_xyz_rpy, se3_inverse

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


# --------------------------------------------------------------------------------------------- readers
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


def _pose_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quat)
    T[:3, 3] = pos
    return T


# --------------------------------------------------------------------------------------------- cameras
def camera_calibration(name: str, cam: dict, raw: Path, conv: dict, out_hw: Sequence[int]) -> CameraCalibration:
    K, G_camera_image = read_camera_model(raw / conv["paths"]["models"], cam["model"])
    G_camera_vehicle = read_extrinsic(raw / conv["paths"]["extrinsics"] / f"{cam['extrinsics']}.txt")
    T_body_cam = F_FLIP @ se3_inverse(G_camera_vehicle) @ G_camera_image
    W, H = (int(v) for v in cam["raw_size"])
    _, K_out = crop_and_resize(np.zeros((H, W, 1), np.uint8), K, cam.get("crop"), out_hw)
    return CameraCalibration(name, K_out, int(out_hw[1]), int(out_hw[0]), T_body_cam)


def process_image(raw_img: np.ndarray, pattern: str, map_u, map_v, crop, out_hw) -> np.ndarray:
    rgb = demosaic(raw_img, pattern)
    und = cv2.remap(rgb, map_u, map_v, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    out, _ = crop_and_resize(und, np.eye(3), crop, out_hw)
    return out


_STATE: dict = {}


def _init_worker(cams: dict, lut_paths: dict, out_hw) -> None:
    _STATE.clear()
    _STATE["cams"] = cams
    _STATE["luts"] = {
        n: read_distortion_lut(lut_paths[n], int(c["raw_size"][0]), int(c["raw_size"][1])) for n, c in cams.items()
    }
    _STATE["lut_paths"] = lut_paths
    _STATE["out_hw"] = out_hw


def _load_frame(job: dict) -> tuple[dict, np.ndarray]:
    """One frame's converted images {camera: RGB} and merged scan (N, 4) in the body frame (worker side)."""
    images = {}
    for name, src in job["images"].items():
        cam = _STATE["cams"][name]
        raw_img = read_raw_image(src, cv2.IMREAD_UNCHANGED)
        if raw_img.ndim != 2:
            raise RawDataError(f"{src}: expected a single-channel Bayer PNG, got shape {raw_img.shape}")
        W, H = (int(v) for v in cam["raw_size"])
        if raw_img.shape != (H, W):
            raise CalibrationMismatchError(
                f"{src}: image is {raw_img.shape[1]}x{raw_img.shape[0]} (width x height) but camera '{name}' "
                f"(model {cam['model']}, LUT {_STATE['lut_paths'][name]}) is {W}x{H}"
            )
        mu, mv = _STATE["luts"][name]
        images[name] = process_image(raw_img, cam["bayer"], mu, mv, cam.get("crop"), _STATE["out_hw"])
    parts = []
    for src, T in zip(job["scans"], job["scan_T"]):
        p = read_velodyne_bin(src)
        xyz = p[:, :3].astype(np.float64) @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]
        parts.append(np.c_[xyz, p[:, 3]].astype(np.float32))
    pts = np.concatenate(parts)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if job.get("max_range"):
        pts = pts[np.linalg.norm(pts[:, :2], axis=1) <= float(job["max_range"])]
    return images, pts


def _frame_job(job: dict) -> dict:
    return run_frame(job, _load_frame)


# --------------------------------------------------------------------------------------------- conversion
def _candidates(raw: Path, session: str, conv: dict, report: ConversionReport, T_vehicle_ins, origin, lidar_T):
    """velodyne_left scans with an INS pose, a velodyne_right partner and every camera image."""
    tdir = raw / conv["paths"]["traversal"].format(session=session)
    if not tdir.is_dir():
        raise RawDataError(f"{tdir}: traversal folder for session {session} is missing")
    ins_path = tdir / conv["paths"]["ins"]
    ins_t, ins_v, dropped = read_ins(ins_path, conv.get("ins_good_status"))
    if dropped:
        report.skip(session, "INS rows dropped (status, NaN or repeated timestamp)", str(ins_path), dropped)
    ins_pos, ins_q = ins_to_map(ins_v, T_vehicle_ins, origin)
    gap = int(conv["pose_max_gap_us"])

    lts = read_timestamps(tdir / "velodyne_left.timestamps")
    rts = read_timestamps(tdir / "velodyne_right.timestamps")
    pos, quat, ok = interpolate_poses(ins_t, ins_pos, ins_q, lts, gap)
    if (~ok).any():
        report.skip(
            session, f"no INS pose within {gap} us (outside the track or in a gap)", f"{lts[~ok][0]}", int((~ok).sum())
        )
    keep = ok.copy()
    ri = match_nearest(lts, rts, int(conv["lidar_tolerance_us"]))
    rpos, rquat, rok = interpolate_poses(ins_t, ins_pos, ins_q, np.where(ri >= 0, rts[np.maximum(ri, 0)], 0), gap)
    miss = keep & ((ri < 0) | ~rok)
    if miss.any():
        report.skip(
            session, f"no velodyne_right scan (with pose) within {conv['lidar_tolerance_us']} us", "", int(miss.sum())
        )
    keep &= ~miss
    lpath = np.array([str(tdir / "velodyne_left" / f"{t}.bin") for t in lts], dtype=object)
    rpath = np.array([str(tdir / "velodyne_right" / f"{rts[j]}.bin") if j >= 0 else "" for j in ri], dtype=object)
    for side, paths in (("left", lpath), ("right", rpath)):
        exists = np.array([bool(p) and os.path.isfile(p) for p in paths])
        gone = keep & ~exists
        if gone.any():
            report.skip(session, f"missing velodyne_{side} .bin", paths[np.flatnonzero(gone)[0]], int(gone.sum()))
        keep &= exists
        sizes = np.array([os.path.getsize(p) if e else 0 for p, e in zip(paths, exists)])
        bad = keep & (sizes % 16 != 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            report.skip(
                session, f"truncated velodyne_{side} .bin (size not a multiple of 16 bytes)", paths[i], int(bad.sum())
            )
            if conv.get("strict"):
                read_velodyne_bin(paths[i])
        keep &= ~bad
    img = {}
    for name, cam in conv["cameras"].items():
        cts = read_timestamps(tdir / cam["timestamps"])
        m = match_nearest(lts, cts, int(conv["image_tolerance_us"]))
        paths = np.array([str(tdir / cam["dir"] / f"{cts[j]}.png") if j >= 0 else "" for j in m], dtype=object)
        exists = np.array([bool(p) and os.path.isfile(p) for p in paths])
        gone = keep & ~exists
        if gone.any():
            i = int(np.flatnonzero(gone)[0])
            report.skip(
                session,
                f"missing {name} image within {conv['image_tolerance_us']} us",
                paths[i] or f"{tdir / cam['dir']} (no timestamp near {lts[i]})",
                int(gone.sum()),
            )
            if conv.get("strict"):
                raise RawDataError(f"{paths[i] or tdir / cam['dir']}: image for frame {lts[i]} is missing")
        keep &= exists
        img[name] = paths
    idx = np.flatnonzero(keep)
    T_body_left, T_body_right = lidar_T

    def job(i: int) -> dict:
        k = idx[i]  # the right scan moved into the body frame at the left scan's time
        T_bl_br = se3_inverse(_pose_matrix(pos[k], quat[k])) @ _pose_matrix(rpos[k], rquat[k])
        return {
            "images": {n: img[n][k] for n in conv["cameras"]},
            "scans": [lpath[k], rpath[k]],
            "scan_T": [T_body_left.tolist(), (T_bl_br @ T_body_right).tolist()],
            "max_range": conv.get("scan_max_range"),
        }

    return Candidates(
        timestamp_us=lts[idx],
        position=pos[idx],
        quaternion=quat[idx],
        job=job,
        # regions are in (northing, easting): map x = northing - N0, y = -(easting - E0)
        native_xy=np.c_[pos[idx, 0] + origin[0], -pos[idx, 1] + origin[1]],
    )


def prepare_oxford(data_cfg, options=None, **_) -> Path:
    """``python -m bevpr.prepare data=oxford data.raw_root=DIR``: convert the configured traversals.

    Same behaviour as :func:`bevpr.data.nclt.prepare_nclt`: resumable, atomic per frame; per-frame
    problems skipped, counted and reported (``data.convert.strict`` raises instead); calibration
    problems (missing model/LUT/extrinsics, image size vs camera model) raise.
    """
    cfg = as_dict(data_cfg)
    conv = cfg["convert"]
    options = options_from_config(conv, as_dict(options))
    conv["strict"] = options.strict
    raw = raw_root(cfg, "oxford")
    out_hw = [int(v) for v in cfg["image_size"]]

    ext_dir = raw / conv["paths"]["extrinsics"]
    T_vehicle_ins = read_extrinsic(ext_dir / "ins.txt")
    T_body_left = F_FLIP @ read_extrinsic(ext_dir / "velodyne_left.txt")
    T_body_right = F_FLIP @ read_extrinsic(ext_dir / "velodyne_right.txt")
    cams = conv["cameras"]
    calib = RigCalibration(tuple(camera_calibration(n, c, raw, conv, out_hw) for n, c in cams.items()), T_body_left)
    lut_paths = {n: str(raw / conv["paths"]["models"] / f"{c['model']}_distortion_lut.bin") for n, c in cams.items()}
    _init_worker(cams, lut_paths, out_hw)  # validates every LUT once

    spec = RegionSpec.from_cfg(cfg["regions"])
    origin = [float(v) for v in (cfg.get("map_origin") or spec.test_center)]
    lidar_T = (T_body_left, T_body_right)
    converter = Converter(
        source="Oxford Radar RobotCar",
        raw=raw,
        calibration=calib,
        candidates=lambda s, report: _candidates(raw, s, conv, report, T_vehicle_ins, origin, lidar_T),
        frame_job=_frame_job,
        params={"conv": {k: v for k, v in conv.items() if k != "strict"}, "image_size": out_hw},
        initializer=_init_worker,
        initargs=(cams, lut_paths, out_hw),
        region_frame="UTM (northing, easting) metres",
        manifest={
            "map_frame": "x = northing - N0, y = -(easting - E0), z = up; origin (N0, E0) = map_origin_utm",
            "map_origin_utm": origin,
            "T_body_velodyne_right": T_body_right.tolist(),
        },
    )
    return run_conversion(converter, cfg["root"], cfg.get("name", "oxford"), cfg["sessions"], spec, options)
