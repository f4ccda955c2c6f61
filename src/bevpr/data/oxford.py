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

Conventions (docs/design.md; all decisions here):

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
  0-based pixel centres, the convention of docs/design.md); then a crop (x0, y0, w, h) and a resize to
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
    run_conversion,
)
from bevpr.data.format import CameraCalibration, RigCalibration
from bevpr.data.frame_jobs import read_raw_image, run_frame
from bevpr.data.oxford_readers import (  # noqa: F401  (the readers are part of this module's API)
    BAYER_CODES,
    INS_COLUMNS,
    demosaic,
    ins_to_map,
    read_camera_model,
    read_distortion_lut,
    read_extrinsic,
    read_ins,
    read_timestamps,
    read_velodyne_bin,
)
from bevpr.data.raw_utils import (
    F_FLIP,
    CalibrationMismatchError,
    ConversionReport,
    RawDataError,
    RegionSpec,
    crop_and_resize,
    interpolate_poses,
    match_nearest,
)
from bevpr.geometry.transforms import quat_to_matrix, se3_inverse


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
