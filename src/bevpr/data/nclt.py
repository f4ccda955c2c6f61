"""NCLT (UMich North Campus Long-Term) -> place dataset.

Raw layout expected under ``data.raw_root`` (docs/datasets.md)::

    <raw>/<date>/velodyne_sync/<utime>.bin       (from <date>_vel.tar.gz)
    <raw>/<date>/lb3/Cam1..Cam5/<utime>.tiff      (from <date>_lb3.tar.gz)
    <raw>/ground_truth/groundtruth_<date>.csv     (or <raw>/<date>/groundtruth_<date>.csv)
    <raw>/cam_params/K_camN.csv, x_lb3_cN.csv     (cam_params.zip)
    <raw>/U2D/U2D_CamN_1616X1232.txt              (U2D_ALL_1616X1232.tar.gz)

Conventions (docs/design.md; all decisions here):

- NCLT's body frame is x forward, y right, z down, and its ground truth is a local NED world
  (x north, y east, z down) with R = Rz(heading) Ry(pitch) Rx(roll). Ours are z-up, so with
  F = diag(1, -1, -1): ``T_map_body = F T_ned_nbody F`` (map x = north, y = west, z = up; our yaw
  = -heading), scans ``p_body = F p_nclt`` (y and z negated), extrinsics ``T_body_x = F T_nbody_x``.
  Regions are configured in NCLT's own local NED metres (test centre (50, -50)).
- ``velodyne_sync`` points are already in NCLT's body frame (the devkit projects them with the
  camera chain only), so no LiDAR extrinsic is applied; ``T_body_lidar`` records the published
  body<-velodyne pose for provenance.
- Images: U2D undistortion in the stored 1616x1232 orientation (where K_camN is defined), then
  ``cv2.ROTATE_90_CLOCKWISE`` (pixel (u, v) -> (H - 1 - v, u); K via
  :func:`bevpr.geometry.camera.rotate_intrinsics_cw`, camera frame via ``rotate_cw_camera_transform``),
  then the sky/ground crop (x0, y0, w, h) in the upright image, then resize to ``image_size``; K is
  adjusted at every step with the pixel convention of docs/design.md. The default crop [182, 400, 900, 600] is
  the release's rows 150:1050, cols 400:1000 of the stored image, expressed upright.
- Camera chain: ``T_nbody_cam = T_body_lb3 (devkit constant) @ T_lb3_cN (x_lb3_cN.csv)``; both are
  "ssc" 6-vectors (x, y, z metres; roll, pitch, yaw degrees; R = Rz Ry Rx), built as matrices
  directly (pitch is near 90 deg: no Euler round trips).
"""

from __future__ import annotations

import os
import re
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
    run_conversion,
)
from bevpr.data.format import CameraCalibration, RigCalibration
from bevpr.data.frame_jobs import read_raw_image, run_frame
from bevpr.data.raw_utils import (
    F_FLIP,
    CalibrationMismatchError,
    ConversionReport,
    RawDataError,
    crop_and_resize,
    flip_pose,
    interpolate_poses,
    match_nearest,
    read_numeric_csv,
    require_file,
    se3_from_xyz_rpy_batch,
)
from bevpr.geometry.camera import rotate_cw_camera_transform, rotate_intrinsics_cw
from bevpr.geometry.transforms import matrix_to_quat, se3_from_xyz_rpy

VELODYNE_SYNC_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("intensity", "u1"), ("laser", "u1")])
VELODYNE_SCALE = 0.005  # metres per unit
VELODYNE_OFFSET = -100.0  # metres
T_BODY_LB3_SSC = (0.035, 0.002, -1.23, -179.93, -0.23, 0.50)  # devkit constant, degrees
T_BODY_VELODYNE_SSC = (0.002, -0.004, -0.957, 0.807, 0.166, -90.703)  # published, degrees (provenance)


# --------------------------------------------------------------------------------------------- readers
def read_velodyne_sync(path: str | os.PathLike) -> np.ndarray:
    """A ``velodyne_sync/<utime>.bin`` scan -> (N, 4) float32 x, y, z (metres), intensity (0..255).

    The frame is the one the file stores: NCLT's body frame (x forward, y right, z down); the
    converter flips y and z into ours. Records are 8 bytes: uint16 x, y, z (value * 0.005 - 100 m),
    uint8 intensity, uint8 laser id (dropped).
    """
    path = Path(path)
    require_file(path, "velodyne_sync scan")
    size = path.stat().st_size
    if size % VELODYNE_SYNC_DTYPE.itemsize:
        raise RawDataError(
            f"{path}: truncated velodyne_sync scan: {size} bytes is not a multiple of the "
            f"{VELODYNE_SYNC_DTYPE.itemsize}-byte record"
        )
    rec = np.fromfile(path, dtype=VELODYNE_SYNC_DTYPE)
    out = np.empty((len(rec), 4), dtype=np.float32)
    for k, name in enumerate(("x", "y", "z")):
        out[:, k] = rec[name].astype(np.float32) * np.float32(VELODYNE_SCALE) + np.float32(VELODYNE_OFFSET)
    out[:, 3] = rec["intensity"]
    return out


def read_ground_truth(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, int]:
    """``groundtruth_<date>.csv`` (no header: utime, x, y, z, roll, pitch, heading; NED metres, radians).

    Returns (utime (M,) int64 strictly increasing, values (M, 6) float64 x, y, z, roll, pitch,
    heading, number of rows dropped). Rows with a NaN/inf field and repeated or decreasing
    timestamps are dropped (the caller reports the count).
    """
    path = Path(path)
    a = read_numeric_csv(path, 7, "NCLT ground truth (utime, x, y, z, roll, pitch, heading)")
    finite = np.all(np.isfinite(a), axis=1)
    a = a[finite]
    t = np.rint(a[:, 0]).astype(np.int64)
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    inc = np.concatenate([[True], np.diff(t) > 0]) if len(t) else np.zeros(0, bool)
    dropped = int((~finite).sum() + (~inc).sum())
    if not inc.any():
        raise RawDataError(f"{path}: ground truth has no valid (finite) rows")
    return t[inc], a[inc, 1:], dropped


def ned_poses_to_map(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NED (M, 6) x, y, z, roll, pitch, heading -> our map poses: positions (M, 3), quats (M, 4).

    T_map_body = F T_ned_nbody F with F = diag(1, -1, -1): position (x, -y, -z), yaw = -heading.
    """
    T = flip_pose(se3_from_xyz_rpy_batch(values))
    return T[:, :3, 3].copy(), matrix_to_quat(T[:, :3, :3])


def ssc_to_homo(ssc: Sequence[float]) -> np.ndarray:
    """NCLT devkit 6-vector (x, y, z metres; roll, pitch, yaw degrees) -> 4x4, R = Rz Ry Rx."""
    x, y, z, r, p, h = (float(v) for v in ssc)
    return se3_from_xyz_rpy(x, y, z, np.deg2rad(r), np.deg2rad(p), np.deg2rad(h))


def read_intrinsics(path: str | os.PathLike) -> np.ndarray:
    """``K_camN.csv`` (3 lines of 3 comma-separated floats) -> (3, 3)."""
    K = read_numeric_csv(Path(path), 3, "Ladybug3 intrinsics K_camN.csv")
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RawDataError(f"{path}: K_camN.csv must be a 3x3 matrix with positive focal lengths")
    return K


def read_lb3_extrinsic(path: str | os.PathLike) -> np.ndarray:
    """``x_lb3_cN.csv`` (one line: x, y, z, roll, pitch, yaw; metres, degrees) -> T_lb3_cam (4, 4)."""
    x = read_numeric_csv(Path(path), 6, "Ladybug3 extrinsic x_lb3_cN.csv")
    if x.shape[0] != 1:
        raise RawDataError(f"{path}: x_lb3_cN.csv must have exactly one row, found {x.shape[0]}")
    return ssc_to_homo(x[0])


def read_u2d(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``U2D_CamN_<W>X<H>.txt`` -> (map_u, map_v) float32 (H, W) for ``cv2.remap``.

    Line 1 is a header whose digits and commas reduce to "W,H"; then W*H lines ``row col
    distorted_row distorted_col``: for each undistorted pixel, where to sample the distorted image.
    """
    path = Path(path)
    require_file(path, "Ladybug3 undistortion map (U2D)")
    with open(path) as f:
        header = f.readline()
        body = f.read()
    nums = [s for s in re.sub(r"[^0-9,]", "", header).split(",") if s]
    if len(nums) < 2:
        raise RawDataError(f"{path}: U2D header must give 'width, height', got {header.strip()!r}")
    W, H = int(nums[0]), int(nums[1])
    vals = np.fromstring(body, sep=" ")  # noqa: NPY201 - text mode is not deprecated
    if vals.size != 4 * W * H:
        raise RawDataError(f"{path}: U2D map must have {W}x{H} = {W * H} lines of 4 numbers, found {vals.size / 4:g}")
    vals = vals.reshape(-1, 4)
    r, c = vals[:, 0].astype(np.int64), vals[:, 1].astype(np.int64)
    if r.min() < 0 or r.max() >= H or c.min() < 0 or c.max() >= W:
        raise RawDataError(f"{path}: U2D row/col indices outside the {W}x{H} image")
    map_u = np.zeros((H, W), np.float32)
    map_v = np.zeros((H, W), np.float32)
    map_u[r, c] = vals[:, 3]
    map_v[r, c] = vals[:, 2]
    return map_u, map_v


def load_u2d_cached(path: Path, cache_dir: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_u2d` with a .npz cache next to the output (parsing 2M text lines takes a while)."""
    if cache_dir is None:
        return read_u2d(path)
    st = Path(path).stat()
    cp = Path(cache_dir) / f"{Path(path).stem}_{st.st_size}_{st.st_mtime_ns}.npz"
    if cp.is_file():
        z = np.load(cp)
        return z["map_u"], z["map_v"]
    mu, mv = read_u2d(path)
    import io

    from bevpr.data.format import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, map_u=mu, map_v=mv)
    atomic_write_bytes(cp, buf.getvalue())
    return mu, mv


# --------------------------------------------------------------------------------------------- calibration
def camera_calibration(
    cam: int,
    cam_params_dir: Path,
    stored_wh: tuple[int, int],
    crop_xywh: Sequence[int] | None,
    out_hw: Sequence[int],
    T_body_lb3_ssc: Sequence[float] = T_BODY_LB3_SSC,
) -> CameraCalibration:
    """Calibration of Ladybug3 camera ``cam`` for the converted (undistorted, upright, cropped,
    resized) images, in our body frame."""
    K = read_intrinsics(cam_params_dir / f"K_cam{cam}.csv")
    T_lb3_cam = read_lb3_extrinsic(cam_params_dir / f"x_lb3_c{cam}.csv")
    T_nbody_cam = ssc_to_homo(T_body_lb3_ssc) @ T_lb3_cam  # stored-orientation camera in NCLT body
    T_body_cam = F_FLIP @ T_nbody_cam @ rotate_cw_camera_transform()  # upright camera in our body
    W_s, H_s = stored_wh
    K_up = rotate_intrinsics_cw(K, H_s)  # upright image is H_s wide, W_s tall
    dummy = np.zeros((W_s, H_s, 1), np.uint8)
    _, K_out = crop_and_resize(dummy, K_up, crop_xywh, out_hw)
    return CameraCalibration(f"Cam{cam}", K_out, int(out_hw[1]), int(out_hw[0]), T_body_cam)


def process_image(img: np.ndarray, map_u: np.ndarray, map_v: np.ndarray, crop_xywh, out_hw) -> np.ndarray:
    """Stored distorted RGB (H_s, W_s, 3) -> undistorted, upright, cropped, resized RGB."""
    und = cv2.remap(img, map_u, map_v, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    up = cv2.rotate(und, cv2.ROTATE_90_CLOCKWISE)
    out, _ = crop_and_resize(up, np.eye(3), crop_xywh, out_hw)
    return out


# --------------------------------------------------------------------------------------------- per frame
_STATE: dict = {}


def _init_worker(u2d_paths: dict, cache_dir, crop, out_hw, scan_max_range) -> None:
    _STATE.clear()
    _STATE["maps"] = {cam: load_u2d_cached(Path(p), cache_dir) for cam, p in u2d_paths.items()}
    _STATE["u2d_paths"] = u2d_paths
    _STATE["crop"], _STATE["out_hw"], _STATE["max_range"] = crop, out_hw, scan_max_range


def _load_frame(job: dict) -> tuple[dict, np.ndarray]:
    """One frame's converted images {CamN: RGB} and scan (N, 4) in our body frame (worker side)."""
    images = {}
    for cam, src in job["images"].items():
        img = read_raw_image(src, cv2.IMREAD_COLOR)
        mu, mv = _STATE["maps"][cam]
        if img.shape[:2] != mu.shape:
            raise CalibrationMismatchError(
                f"{src}: image is {img.shape[1]}x{img.shape[0]} (width x height) but its undistortion map "
                f"{_STATE['u2d_paths'][cam]} is {mu.shape[1]}x{mu.shape[0]}"
            )
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        images[cam] = process_image(img, mu, mv, _STATE["crop"], _STATE["out_hw"])
    pts = read_velodyne_sync(job["scan"])
    pts[:, 1:3] *= -1.0  # NCLT body (z down) -> ours (z up): p = F p
    if _STATE["max_range"]:
        pts = pts[np.linalg.norm(pts[:, :2], axis=1) <= float(_STATE["max_range"])]
    return images, pts


def _frame_job(job: dict) -> dict:
    return run_frame(job, _load_frame)


# --------------------------------------------------------------------------------------------- conversion
def _find_ground_truth(raw: Path, session: str, patterns: Sequence[str]) -> Path:
    tried = [raw / p.format(session=session) for p in patterns]
    for p in tried:
        if p.is_file():
            return p
    raise RawDataError(f"{tried[0]}: NCLT ground truth for session {session} is missing (also tried {tried[1:]})")


def _list_stems(d: Path, suffix: str) -> tuple[np.ndarray, list[str]]:
    if not d.is_dir():
        return np.zeros(0, np.int64), []
    names = sorted(e.name for e in os.scandir(d) if e.name.endswith(suffix) and e.name[: -len(suffix)].isdigit())
    return np.array([int(n[: -len(suffix)]) for n in names], dtype=np.int64), names


def _candidates(raw: Path, session: str, conv: dict, cams: list[int], report: ConversionReport) -> Candidates:
    """Scan timestamps with a ground-truth pose, all camera images and a well-sized scan file."""
    vdir = raw / conv["paths"]["velodyne"].format(session=session)
    ts, names = _list_stems(vdir, ".bin")
    if len(ts) == 0:
        raise RawDataError(f"{vdir}: no velodyne_sync scans (<utime>.bin) found for session {session}")
    gt_path = _find_ground_truth(raw, session, conv["paths"]["ground_truth"])
    gt_t, gt_v, dropped = read_ground_truth(gt_path)
    if dropped:
        report.skip(session, "ground-truth rows dropped (NaN or repeated timestamp)", str(gt_path), dropped)
    gt_pos, gt_q = ned_poses_to_map(gt_v)
    pos, quat, ok = interpolate_poses(gt_t, gt_pos, gt_q, ts, int(conv["pose_max_gap_us"]))
    keep = ok.copy()
    if (~ok).any():
        report.skip(
            session,
            f"no ground-truth pose within {conv['pose_max_gap_us']} us (outside the track or in a gap)",
            f"{vdir / names[int(np.flatnonzero(~ok)[0])]}",
            int((~ok).sum()),
        )
    idir = raw / conv["paths"]["images"].format(session=session)
    img_files: dict[int, np.ndarray] = {}
    for cam in cams:
        cts, cnames = _list_stems(idir / f"Cam{cam}", conv["image_suffix"])
        m = match_nearest(ts, cts, int(conv["image_tolerance_us"]))
        miss = keep & (m < 0)
        if miss.any():
            missing = idir / f"Cam{cam}" / f"{ts[np.flatnonzero(miss)[0]]}{conv['image_suffix']}"
            report.skip(
                session, f"missing Cam{cam} image within {conv['image_tolerance_us']} us", str(missing), int(miss.sum())
            )
            if conv.get("strict"):
                raise RawDataError(f"{missing}: image is missing (no Cam{cam} image within the tolerance)")
        keep &= m >= 0
        img_files[cam] = np.array([str(idir / f"Cam{cam}" / cnames[j]) if j >= 0 else "" for j in m], dtype=object)
    sizes = np.array([(vdir / n).stat().st_size for n in names])
    bad = keep & (sizes % VELODYNE_SYNC_DTYPE.itemsize != 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        report.skip(
            session,
            "truncated velodyne_sync scan (size not a multiple of 8 bytes)",
            str(vdir / names[i]),
            int(bad.sum()),
        )
        if conv.get("strict"):
            read_velodyne_sync(vdir / names[i])  # raises, naming the file
    keep &= ~bad
    idx = np.flatnonzero(keep)
    scans = [str(vdir / names[i]) for i in idx]
    images = {f"Cam{cam}": img_files[cam][idx] for cam in cams}
    return Candidates(
        timestamp_us=ts[idx],
        position=pos[idx],
        quaternion=quat[idx],
        job=lambda i: {"scan": scans[i], "images": {c: str(v[i]) for c, v in images.items()}},
        native_xy=pos[idx, :2] * np.array([1.0, -1.0]),  # regions are in NED: x north, y east = -map y
    )


def prepare_nclt(data_cfg, options=None, **_) -> Path:
    """``python -m bevpr.prepare data=nclt data.raw_root=DIR``: convert the configured NCLT sessions.

    Resumable: frames already written with the same conversion parameters are kept; a complete
    session is skipped unless ``options.overwrite``. Per-frame problems (missing camera image,
    truncated or unreadable scan/image, no pose) are skipped, counted and reported at the end (and in
    ``<root>/conversion_report.json``); with ``data.convert.strict`` the first one raises instead.
    Calibration problems (missing file, image size vs undistortion map) always raise.
    """
    cfg = as_dict(data_cfg)
    conv = cfg["convert"]
    options = options_from_config(conv, as_dict(options))
    conv["strict"] = options.strict
    raw = raw_root(cfg, "nclt")
    root = Path(cfg["root"]).expanduser()
    root.mkdir(parents=True, exist_ok=True)
    cams = [int(c) for c in conv["cameras"]]
    out_hw = [int(v) for v in cfg["image_size"]]
    crop = conv.get("crop")

    # calibration, once
    cam_dir = raw / conv["paths"]["cam_params"]
    u2d_paths = {}
    for cam in cams:
        p = raw / conv["paths"]["u2d"] / conv["u2d_name"].format(cam=cam)
        require_file(p, f"Ladybug3 undistortion map for Cam{cam}")
        u2d_paths[f"Cam{cam}"] = str(p)
    worker_args = (u2d_paths, root / ".cache", crop, out_hw, conv.get("scan_max_range"))
    _init_worker(*worker_args)  # parses (and caches) the undistortion maps once
    stored_wh = {cam: _STATE["maps"][f"Cam{cam}"][0].shape[::-1] for cam in cams}
    calib = RigCalibration(
        tuple(camera_calibration(c, cam_dir, stored_wh[c], crop, out_hw, conv["T_body_lb3"]) for c in cams),
        F_FLIP @ ssc_to_homo(T_BODY_VELODYNE_SSC),
    )
    converter = Converter(
        source="NCLT",
        raw=raw,
        calibration=calib,
        candidates=lambda s, report: _candidates(raw, s, conv, cams, report),
        frame_job=_frame_job,
        params={"conv": {k: v for k, v in conv.items() if k != "strict"}, "image_size": out_hw},
        initializer=_init_worker,
        initargs=worker_args,
        region_frame="NCLT local NED metres (x north, y east); map frame = (x, -y, -z)",
        manifest={"map_frame": "x north, y west, z up (NCLT local NED with y and z negated)"},
    )
    return run_conversion(converter, root, cfg.get("name", "nclt"), cfg["sessions"], cfg["regions"], options)
