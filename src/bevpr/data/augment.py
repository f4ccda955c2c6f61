"""Training augmentation: per-camera photometric jitter and random erasing, and the exact random-yaw
augmentation of the body frame (docs/design.md, "Rotation invariance").

Every random draw comes from a ``numpy.random.Generator`` handed in by the caller (seeded per sample
by the batch sampler), so augmentation is reproducible whatever the number of workers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevpr.geometry.transforms import rot_z, wrap_angle

_GRAY = np.array([0.299, 0.587, 0.114], dtype=np.float32)


@dataclass
class CameraAugment:
    """Colour jitter (brightness, contrast, saturation factors in [1 - x, 1 + x]) and random erasing.

    ``erase_p`` is the per-camera probability of erasing one rectangle of ``erase_area`` (fraction of
    the image) and aspect ratio in ``erase_ratio``; erased pixels become 0 after normalization (the
    ImageNet mean).
    """

    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    erase_p: float = 0.3
    erase_area: tuple[float, float] = (0.02, 0.15)
    erase_ratio: tuple[float, float] = (0.3, 3.3)

    def jitter(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """img (H, W, 3) float32 in [0, 1] -> jittered copy, clipped to [0, 1]."""
        out = img
        if self.brightness > 0:
            out = out * np.float32(rng.uniform(1 - self.brightness, 1 + self.brightness))
        if self.contrast > 0:
            m = np.float32((out @ _GRAY).mean())
            out = (out - m) * np.float32(rng.uniform(1 - self.contrast, 1 + self.contrast)) + m
        if self.saturation > 0:
            g = (out @ _GRAY)[..., None]
            out = (out - g) * np.float32(rng.uniform(1 - self.saturation, 1 + self.saturation)) + g
        return np.clip(out, 0.0, 1.0, out=out if out is not img else None).astype(np.float32, copy=False)

    def erase(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """img (3, H, W) normalized -> with one rectangle set to 0 with probability ``erase_p`` (in place)."""
        if self.erase_p <= 0 or rng.random() >= self.erase_p:
            return img
        _, H, W = img.shape
        for _ in range(10):
            area = rng.uniform(*self.erase_area) * H * W
            ratio = np.exp(rng.uniform(np.log(self.erase_ratio[0]), np.log(self.erase_ratio[1])))
            h = int(round(np.sqrt(area * ratio)))
            w = int(round(np.sqrt(area / ratio)))
            if 0 < h < H and 0 < w < W:
                y0 = int(rng.integers(0, H - h + 1))
                x0 = int(rng.integers(0, W - w + 1))
                img[:, y0 : y0 + h, x0 : x0 + w] = 0.0
                break
        return img


def yaw_matrix(d: float) -> np.ndarray:
    """4x4 homogeneous R_z(d)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(d)
    return T


def rotate_body_frame(
    d: float,
    T_body_cam: np.ndarray,
    yaw: float,
    points: np.ndarray | None = None,
    T_body_lidar: np.ndarray | None = None,
) -> tuple[np.ndarray, float, np.ndarray | None, np.ndarray | None]:
    """Rotate the body frame by yaw ``d`` (radians): exact, images untouched.

    The new body frame B' has p_B' = R_z(d) p_B, so ``T_body'_cam = R_z(d) T_body_cam`` (same for the
    LiDAR), points are rotated by R_z(d), and the pose yaw becomes ``yaw - d`` (a landmark dead ahead
    now has bearing +d).

    Args:
        T_body_cam: (V, 4, 4); points: (P, >=3) body-frame x, y, z(, intensity); T_body_lidar (4, 4).
    Returns:
        (T_body_cam', yaw', points', T_body_lidar') with the same dtypes.
    """
    Rz = yaw_matrix(d)
    T_out = (Rz[None] @ T_body_cam.astype(np.float64)).astype(T_body_cam.dtype)
    pts_out = None
    if points is not None:
        pts_out = points.copy()
        pts_out[:, :3] = (points[:, :3].astype(np.float64) @ Rz[:3, :3].T).astype(points.dtype)
    lid_out = None if T_body_lidar is None else (Rz @ T_body_lidar.astype(np.float64)).astype(T_body_lidar.dtype)
    new_yaw = float(wrap_angle(yaw - d))
    return T_out, new_yaw, pts_out, lid_out
