"""Test helper (training engineer): writes small true-format place datasets with SessionWriter.

A 2D world of coloured pillars is ray-cast into a 4-camera rig (front, left, rear, right; 90 deg
field of view each), so images really depend on position and heading: retrieval can be learned.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bevpr.data.format import CameraCalibration, RigCalibration, SessionWriter, write_dataset_manifest
from bevpr.geometry.transforms import make_se3, matrix_to_quat, rot_z

# camera (OpenCV) axes in a body frame looking forward: x_cam = -y_body, y_cam = -z_body, z_cam = x_body
R_BODY_CAMFWD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_rig(width: int = 64, height: int = 32, num_cameras: int = 4) -> RigCalibration:
    f = width / 2.0 / math.tan(math.radians(45.0))  # 90 deg horizontal FOV
    K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])
    cams = []
    for c in range(num_cameras):
        yaw = c * 2 * math.pi / num_cameras
        T = make_se3(rot_z(yaw) @ R_BODY_CAMFWD, [0.1 * math.cos(yaw), 0.1 * math.sin(yaw), 1.5])
        cams.append(CameraCalibration(f"cam{c}", K, width, height, T))
    return RigCalibration(tuple(cams), make_se3(np.eye(3), [0, 0, 1.8]))


def make_world(seed: int = 0, n: int = 120, extent: float = 140.0) -> np.ndarray:
    """Pillars (n, 6): x, y, radius, r, g, b."""
    rng = np.random.default_rng(seed)
    xy = np.stack([rng.uniform(-20, extent + 20, n), rng.uniform(-25, 25, n)], 1)
    xy[:, 1] += np.sign(xy[:, 1]) * 5.0  # keep the road (|y| < 5) clear
    return np.concatenate([xy, rng.uniform(0.5, 1.5, (n, 1)), rng.uniform(20, 255, (n, 3))], 1)


def render(world: np.ndarray, rig: RigCalibration, x: float, y: float, yaw: float) -> dict[str, np.ndarray]:
    """Ray-cast the pillars into every camera: vertical bars whose height falls off with distance."""
    out = {}
    for cam in rig.cameras:
        W, H = cam.width, cam.height
        Kinv = np.linalg.inv(cam.K)
        u = np.arange(W) + 0.0
        rays_cam = Kinv @ np.stack([u, np.full(W, (H - 1) / 2.0), np.ones(W)])
        rays_body = cam.T_body_cam[:3, :3] @ rays_cam
        rays_map = rot_z(yaw) @ rays_body
        d = rays_map[:2] / np.linalg.norm(rays_map[:2], axis=0)  # (2, W)
        o = np.array([x, y]) + (rot_z(yaw) @ cam.T_body_cam[:3, 3])[:2]
        rel = world[:, :2] - o  # (n, 2)
        t = rel @ d  # (n, W) along-ray distance of closest approach
        perp2 = (rel**2).sum(1)[:, None] - t**2
        hit = (t > 0.2) & (perp2 < world[:, 2:3] ** 2)
        dist = np.where(hit, t, np.inf)
        j = dist.argmin(0)
        dmin = dist[j, np.arange(W)]
        img = np.zeros((H, W, 3), np.uint8)
        img[: H // 2] = (150, 180, 230)
        img[H // 2 :] = (90, 90, 80)
        v = np.arange(H)[:, None]
        half = np.where(np.isfinite(dmin), np.minimum(H / 2, 3.0 * H / np.maximum(dmin, 1e-3)), 0)
        mask = np.abs(v - (H - 1) / 2.0) <= half[None]
        col = world[j, 3:6].astype(np.uint8)  # (W, 3)
        img[mask] = np.broadcast_to(col[None], (H, W, 3))[mask]
        out[cam.name] = img
    return out


def region_of(x: float) -> str:
    if x < 60:
        return "train"
    if 66 <= x < 90:
        return "val"
    if 96 <= x:
        return "test"
    return "buffer"


def write_place_dataset(
    root: str | Path,
    sessions: dict | None = None,
    step: float = 1.0,
    length: float = 120.0,
    width: int = 64,
    height: int = 32,
    seed: int = 0,
    with_scans: bool = False,
    region_fn=region_of,
) -> Path:
    """Sessions along a straight road (x from 0 to ``length``), each with its own lateral offset,
    heading (forward or backward) and noise; returns the dataset root."""
    root = Path(root)
    sessions = sessions or {"db": {"offset": 0.0, "backward": False}, "query": {"offset": 0.6, "backward": True}}
    rig = make_rig(width, height)
    world = make_world(seed, extent=length)
    rng = np.random.default_rng(seed + 1)
    for k, (name, spec) in enumerate(sessions.items()):
        w = SessionWriter(root, name, rig)
        xs = np.arange(0.0, length, step) + rng.uniform(0, step / 2)
        if spec.get("backward"):
            xs = xs[::-1]
        for fid, x in enumerate(xs):
            y = spec.get("offset", 0.0) + rng.normal(0, 0.2)
            yaw = (math.pi if spec.get("backward") else 0.0) + rng.normal(0, 0.1)
            q = matrix_to_quat(rot_z(yaw))
            scan = None
            if with_scans:
                n = int(rng.integers(50, 200))
                scan = np.concatenate(
                    [rng.uniform(-20, 20, (n, 2)), rng.uniform(0, 3, (n, 1)), rng.uniform(0, 1, (n, 1))], 1
                ).astype(np.float32)
            w.add_frame(
                fid,
                1_000_000 * (k * 10_000 + fid),
                [x, y, 0.0],
                q.tolist(),
                region_fn(x),
                images=render(world, rig, x, y, yaw),
                scan=scan,
            )
        w.finalize()
    write_dataset_manifest(root, "tiny_test", list(sessions))
    return root


def data_config(root: str | Path, **over) -> dict:
    cfg = {
        "name": "tiny_test",
        "root": str(root),
        "train_sessions": ["db", "query"],
        "val": {"database": "db", "queries": ["query"]},
        "test": {"database": "db", "queries": ["query"]},
        "positive_radius": 2.0,
        "negative_radius": 3.0,
        "revisit_radius": 2.0,
        "max_points": 128,
        "bev_range": 32.0,
        "z_range": [0.0, 8.0],
        "image_size": [32, 64],
    }
    cfg.update(over)
    return cfg
