"""Camera rigs of the synthetic world and the LiDAR mounting.

A rig is a list of pinhole cameras, each given by name, yaw (deg, CCW from body +x), pitch (deg,
positive looks up), horizontal FOV (deg) and position ``xyz`` in the body frame (metres; the body
origin is on the ground, x forward, y left, z up). All cameras of a rig share ``image_size``
(H, W); fy = fx (square pixels) and the principal point is the image centre.

Presets (``data.rig``):

* ``default``: 4 identical cameras front/left/back/right, 90 deg apart, 100 deg HFOV, 1.6 m up,
  0.15 m out from the body origin: four-fold symmetric (a 90 deg body yaw permutes the cameras).
* ``nclt_like``: 5 horizontal cameras 72 deg apart (Ladybug-like), 84 deg HFOV.
* ``oxford_like``: front camera (66 deg HFOV) plus left, rear and right cameras (120 deg HFOV).

``data.rig`` may also be a mapping ``{cameras: [{name, yaw_deg, pitch_deg, hfov_deg, xyz}, ...]}``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from bevpr.data.format import CameraCalibration, RigCalibration
from bevpr.geometry.transforms import make_se3, rot_z

# Body-frame axes of an OpenCV camera looking along body +x: x_cam = -y_body, y_cam = -z_body, z_cam = x_body.
R_BODY_CAMFWD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _ring(names: Sequence[str], hfov: float, height: float, radius: float) -> list[dict]:
    n = len(names)
    cams = []
    for k, name in enumerate(names):
        yaw = 360.0 * k / n
        a = np.deg2rad(yaw)
        cams.append(
            {
                "name": name,
                "yaw_deg": yaw,
                "pitch_deg": 0.0,
                "hfov_deg": hfov,
                "xyz": [radius * np.cos(a), radius * np.sin(a), height],
            }
        )
    return cams


PRESETS: dict[str, list[dict]] = {
    "default": _ring(["front", "left", "back", "right"], 100.0, 1.6, 0.15),
    "nclt_like": _ring(["cam1", "cam2", "cam3", "cam4", "cam5"], 84.0, 1.2, 0.1),
    "oxford_like": [
        {"name": "stereo_centre", "yaw_deg": 0.0, "pitch_deg": -2.0, "hfov_deg": 66.0, "xyz": [1.7, 0.0, 1.5]},
        {"name": "mono_left", "yaw_deg": 90.0, "pitch_deg": -10.0, "hfov_deg": 120.0, "xyz": [0.9, 0.8, 1.2]},
        {"name": "mono_rear", "yaw_deg": 180.0, "pitch_deg": -10.0, "hfov_deg": 120.0, "xyz": [-1.8, 0.0, 1.4]},
        {"name": "mono_right", "yaw_deg": -90.0, "pitch_deg": -10.0, "hfov_deg": 120.0, "xyz": [0.9, -0.8, 1.2]},
    ],
}


def camera_extrinsic(yaw_deg: float, pitch_deg: float, xyz: Sequence[float]) -> np.ndarray:
    """``T_body_cam`` (4, 4) of a camera yawed (CCW) and pitched (up positive) from body +x."""
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    # pitch up = rotation about body -y (right-handed about +y tilts +x down)
    c, s = np.cos(-pitch), np.sin(-pitch)
    R_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return make_se3(rot_z(yaw) @ R_pitch @ R_BODY_CAMFWD, xyz)


def pinhole_K(hfov_deg: float, height: int, width: int) -> np.ndarray:
    """K (3, 3) with the given horizontal FOV over ``width`` pixels, square pixels, centred."""
    fx = (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)
    return np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fx, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def rig_cameras(rig: str | Mapping) -> list[dict]:
    """Camera specs of a preset name or a ``{cameras: [...]}`` mapping (config key ``data.rig``)."""
    if isinstance(rig, str):
        if rig not in PRESETS:
            raise ValueError(f"data.rig: unknown rig preset '{rig}'; presets are {sorted(PRESETS)}")
        return [dict(c) for c in PRESETS[rig]]
    if isinstance(rig, Mapping) and "cameras" in rig:
        cams = [dict(c) for c in rig["cameras"]]
        for i, c in enumerate(cams):
            for key in ("name", "yaw_deg", "hfov_deg", "xyz"):
                if key not in c:
                    raise ValueError(f"data.rig.cameras[{i}] is missing '{key}'")
            c.setdefault("pitch_deg", 0.0)
        return cams
    raise ValueError(f"data.rig must be a preset name {sorted(PRESETS)} or a mapping with 'cameras', got {rig!r}")


def lidar_extrinsic(lidar_cfg: Mapping) -> np.ndarray:
    """``T_body_lidar`` (4, 4): LiDAR ``height`` metres above the body origin, axes aligned with the body."""
    return make_se3(np.eye(3), [0.0, 0.0, float(lidar_cfg.get("height", 1.9))])


def build_rig(rig: str | Mapping, image_size: Sequence[int], lidar_cfg: Mapping | None = None) -> RigCalibration:
    """Nominal rig calibration for ``image_size`` (H, W) (config ``data.image_size``)."""
    if len(image_size) != 2 or min(int(v) for v in image_size) < 8:
        raise ValueError(f"data.image_size must be [H, W] with both >= 8, got {list(image_size)}")
    H, W = int(image_size[0]), int(image_size[1])
    cams = tuple(
        CameraCalibration(
            name=str(c["name"]),
            K=pinhole_K(float(c["hfov_deg"]), H, W),
            width=W,
            height=H,
            T_body_cam=camera_extrinsic(float(c["yaw_deg"]), float(c.get("pitch_deg", 0.0)), c["xyz"]),
        )
        for c in rig_cameras(rig)
    )
    return RigCalibration(cams, lidar_extrinsic(lidar_cfg or {}))
