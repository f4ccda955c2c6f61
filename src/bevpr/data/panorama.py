"""Equirectangular panoramas from the multi-view images through the rig calibration.

A spherical grid of viewing directions in the body frame is projected into every camera (directions
at infinity: only the rotations of ``T_body_cam`` matter); each panorama pixel takes the camera whose
optical axis is closest to its direction among those that see it. The per-pixel source (camera,
u, v) is computed once per rig calibration and cached; building a panorama is then one
``cv2.remap`` over the vertically stacked camera images.

Panorama layout (Hp, Wp): column j looks at bearing ``pi - (j + 0.5) * 2 pi / Wp`` (CCW from body +x),
so the centre column looks forward and the left half of the image shows the rig's left, as a viewer
turning right sees it; row i looks at elevation ``e_max - (i + 0.5) (e_max - e_min) / Hp``.
A body-frame yaw of +d (see :mod:`bevpr.data.augment`) is a roll of the columns by
``-d * Wp / (2 pi)`` (exact for whole columns).
"""

from __future__ import annotations

import hashlib
import math

import cv2
import numpy as np


def panorama_directions(height: int, width: int, elevation_range: tuple[float, float]) -> np.ndarray:
    """Unit viewing directions (Hp, Wp, 3) in the body frame; elevation range (min, max) radians."""
    e_min, e_max = elevation_range
    bearing = math.pi - (np.arange(width) + 0.5) * 2 * math.pi / width
    elev = e_max - (np.arange(height) + 0.5) * (e_max - e_min) / height
    ee, bb = np.meshgrid(elev, bearing, indexing="ij")
    return np.stack([np.cos(ee) * np.cos(bb), np.cos(ee) * np.sin(bb), np.sin(ee)], axis=-1)


def auto_elevation_range(K: np.ndarray, T_body_cam: np.ndarray, image_hw: tuple[int, int]) -> tuple[float, float]:
    """Elevation band (radians) seen by every camera at its centre column: (max of bottoms, min of tops)."""
    H, W = image_hw
    tops, bottoms = [], []
    for k, T in zip(K, T_body_cam):
        Kinv = np.linalg.inv(k)
        for v, out in ((-0.5, tops), (H - 0.5, bottoms)):
            ray = T[:3, :3] @ (Kinv @ np.array([k[0, 2], v, 1.0]))
            out.append(math.atan2(ray[2], math.hypot(ray[0], ray[1])))
    lo, hi = max(bottoms), min(tops)
    if hi <= lo:  # cameras at very different pitches: take the union
        lo, hi = min(bottoms), max(tops)
    return float(lo), float(hi)


class PanoramaProjector:
    """Maps from multi-view images (V, H, W, 3) to a panorama (Hp, Wp, 3), computed once.

    Args:
        K: (V, 3, 3) intrinsics of the images as given; T_body_cam: (V, 4, 4); image_hw: (H, W) of
            every image; pano_hw: (Hp, Wp); elevation_range: (min, max) radians, or None for
            :func:`auto_elevation_range`.
    Attributes:
        camera: (Hp, Wp) int, source camera (-1: no camera sees the direction); map_x, map_y (Hp, Wp)
            float32 source pixel in the stacked image (-1 where unseen).
    """

    def __init__(self, K, T_body_cam, image_hw, pano_hw, elevation_range=None):
        K = np.asarray(K, dtype=np.float64)
        T = np.asarray(T_body_cam, dtype=np.float64)
        H, W = int(image_hw[0]), int(image_hw[1])
        Hp, Wp = int(pano_hw[0]), int(pano_hw[1])
        if elevation_range is None:
            elevation_range = auto_elevation_range(K, T, (H, W))
        self.elevation_range = tuple(float(e) for e in elevation_range)
        self.image_hw, self.pano_hw, self.num_views = (H, W), (Hp, Wp), len(K)
        dirs = panorama_directions(Hp, Wp, self.elevation_range).reshape(-1, 3)  # (P, 3)
        R_cam_body = np.transpose(T[:, :3, :3], (0, 2, 1))  # (V, 3, 3)
        dc = np.einsum("vij,pj->vpi", R_cam_body, dirs)  # (V, P, 3)
        z = dc[..., 2]
        uvw = np.einsum("vij,vpj->vpi", K, dc)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = uvw[..., 0] / uvw[..., 2]
            v = uvw[..., 1] / uvw[..., 2]
        seen = (z > 1e-6) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
        score = np.where(seen, z, -np.inf)  # cosine to the optical axis (dirs are unit)
        cam = score.argmax(axis=0)
        any_seen = seen.any(axis=0)
        p = np.arange(dirs.shape[0])
        uu = np.clip(u[cam, p], 0.0, W - 1.0)
        vv = np.clip(v[cam, p], 0.0, H - 1.0) + cam * H  # no bleeding across stacked images
        self.camera = np.where(any_seen, cam, -1).reshape(Hp, Wp)
        self.map_x = np.where(any_seen, uu, -1.0).astype(np.float32).reshape(Hp, Wp)
        self.map_y = np.where(any_seen, vv, -1.0).astype(np.float32).reshape(Hp, Wp)

    @property
    def coverage(self) -> float:
        """Share of panorama pixels seen by some camera."""
        return float((self.camera >= 0).mean())

    def __call__(self, images: np.ndarray | list[np.ndarray]) -> np.ndarray:
        """images (V, H, W, C) (any dtype cv2 remaps) -> panorama (Hp, Wp, C); unseen pixels 0."""
        stacked = np.ascontiguousarray(np.concatenate(list(images), axis=0))
        if stacked.shape[0] != self.num_views * self.image_hw[0]:
            raise ValueError(f"panorama: expected {self.num_views} images of {self.image_hw}, got {stacked.shape}")
        return cv2.remap(
            stacked, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )


_CACHE: dict[str, PanoramaProjector] = {}


def get_projector(K, T_body_cam, image_hw, pano_hw, elevation_range=None) -> PanoramaProjector:
    """Cached :class:`PanoramaProjector` per (calibration, sizes, elevation range)."""
    h = hashlib.sha1()
    for a in (np.asarray(K, np.float64), np.asarray(T_body_cam, np.float64)):
        h.update(a.tobytes())
    h.update(
        repr((tuple(image_hw), tuple(pano_hw), None if elevation_range is None else tuple(elevation_range))).encode()
    )
    key = h.hexdigest()
    proj = _CACHE.get(key)
    if proj is None:
        proj = _CACHE[key] = PanoramaProjector(K, T_body_cam, image_hw, pano_hw, elevation_range)
    return proj


def yaw_to_columns(d: float, width: int) -> int:
    """Whole panorama columns of a body-frame yaw ``d`` radians (nearest)."""
    return int(round(d * width / (2 * math.pi)))


def roll_for_yaw(pano: np.ndarray, columns: int) -> np.ndarray:
    """Panorama (Hp, Wp, ...) of the body frame rotated by ``columns * 2 pi / Wp``: pano'[:, j] = pano[:, j + k]."""
    return np.roll(pano, -columns, axis=1)
