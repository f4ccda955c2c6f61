"""Rig faults of a session: miscalibrated camera extrinsics and unsynchronized cameras.

Every draw comes from ``faults.seed`` (and the world seed), not from the session's name, so two
sessions with the same seed and different magnitudes perturb the cameras in the same directions,
scaled; another seed is an independent rig (a study draws several seeds per magnitude).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from bevpr.geometry.transforms import make_se3, rot_x, rot_y, rot_z

FAULT_DEFAULTS: dict = {
    "rot_sigma_deg": 0.0,  # per camera roll, pitch, yaw ~ N(0, sigma) (camera frame)
    "trans_sigma_m": 0.0,  # per camera x, y, z ~ N(0, sigma) (body frame)
    "time_offset_s": 0.0,  # camera k captures k * time_offset_s after the frame's time (a rolling trigger)
    "time_jitter_s": 0.0,  # plus a per-camera offset ~ N(0, time_jitter_s)
    "seed": 0,  # which draw: one seed is one (mis)calibrated rig
}


def _rng(world_seed: int, faults: Mapping, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(world_seed), int(faults.get("seed", 0)), 2, stream])


def perturbed_extrinsics(T_body_cam: np.ndarray, faults: Mapping, world_seed: int = 0) -> np.ndarray:
    """Render-time extrinsics (V, 4, 4): each nominal ``T_body_cam`` (V, 4, 4) composed with a random
    rotation (roll, pitch, yaw ~ N(0, rot_sigma_deg)) in the camera frame and a body-frame translation
    ~ N(0, trans_sigma_m) per axis. The dataset records the nominal ones."""
    V = len(T_body_cam)
    rs = np.deg2rad(float(faults.get("rot_sigma_deg", 0.0)))
    ts = float(faults.get("trans_sigma_m", 0.0))
    ang = rs * _rng(world_seed, faults, 0).standard_normal((V, 3))  # unit draws, scaled: same direction per seed
    trans = ts * _rng(world_seed, faults, 1).standard_normal((V, 3))
    out = np.array(T_body_cam, dtype=np.float64, copy=True)
    for v in range(V):
        a = ang[v]
        out[v] = out[v] @ make_se3(rot_z(a[2]) @ rot_y(a[1]) @ rot_x(a[0]), [0, 0, 0])
        out[v, :3, 3] += trans[v]
    return out


def camera_time_offsets(num_cameras: int, faults: Mapping, world_seed: int = 0) -> np.ndarray:
    """Per-camera capture delay (V,) seconds: k * time_offset_s + N(0, time_jitter_s)."""
    k = np.arange(num_cameras, dtype=np.float64)
    jitter = float(faults.get("time_jitter_s", 0.0)) * _rng(world_seed, faults, 2).standard_normal(num_cameras)
    return k * float(faults.get("time_offset_s", 0.0)) + jitter
