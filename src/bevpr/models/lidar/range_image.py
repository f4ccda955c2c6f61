"""LiDAR range image (spherical projection, vectorized) and the small CNN + GeM of the late-fusion baseline.

Range image (B, 4, rows, cols) of a body-frame scan, seen from ``origin`` (the LiDAR's position in the
body frame, from ``T_body_lidar``, or the body origin): column c covers bearings [c, c+1) * 2 pi / cols
counter-clockwise from body +x (the polar BEV's sector convention), row 0 is the highest elevation
(``fov_deg[1]``), the last row the lowest (``fov_deg[0]``); points outside the vertical FOV go to the edge
rows. Each pixel keeps its nearest point (a z-buffer): channels (range / max_range, z * z_scale,
intensity * intensity_scale, occupancy); empty pixels are 0. Masked, non-finite and beyond-``max_range``
points are ignored.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from bevpr.models.aggregators import GeMAggregator
from bevpr.models.layers import PolarConv2d

RANGE_IMAGE_CHANNELS = ("range", "z", "intensity", "occupancy")


def range_image(
    points: torch.Tensor,
    valid: torch.Tensor | None = None,
    rows: int = 32,
    cols: int = 512,
    fov_deg=(-25.0, 15.0),
    max_range: float = 80.0,
    origin: torch.Tensor | None = None,
    z_scale: float = 0.1,
    intensity_scale: float = 1.0,
) -> torch.Tensor:
    """Spherical projection of (B, P, 4) body-frame points -> (B, 4, rows, cols), nearest point per pixel.

    Args:
        origin: (B, 3) projection centre in the body frame (metres), or None for the body origin.
    """
    if points.ndim != 3 or points.shape[-1] < 3:
        raise ValueError(f"points must be (B, P, 4) x, y, z, intensity, got shape {tuple(points.shape)}")
    lo, hi = (math.radians(float(v)) for v in fov_deg)
    if not hi > lo:
        raise ValueError(f"range_image: fov_deg must be (low, high) with high > low, got {fov_deg}")
    B, P = points.shape[:2]
    mask = torch.isfinite(points).all(dim=-1)
    if valid is not None:
        mask = mask & valid.to(torch.bool)
    pts = torch.where(mask.unsqueeze(-1), points, points.new_zeros(()))
    xyz = pts[..., :3] - (origin.unsqueeze(1) if origin is not None else 0.0)
    intensity = pts[..., 3] if pts.shape[-1] > 3 else torch.zeros_like(pts[..., 0])
    rng = torch.linalg.norm(xyz, dim=-1)
    mask = mask & (rng > 1e-3) & (rng < max_range)
    bearing = torch.remainder(torch.atan2(xyz[..., 1], xyz[..., 0]), 2.0 * math.pi)
    elev = torch.atan2(xyz[..., 2], torch.linalg.norm(xyz[..., :2], dim=-1))
    col = torch.floor(bearing * (cols / (2.0 * math.pi))).long().clamp(0, cols - 1)
    row = torch.floor((hi - elev) * (rows / (hi - lo))).long().clamp(0, rows - 1)
    n_pix = rows * cols
    pix = row * cols + col + torch.arange(B, device=points.device).unsqueeze(1) * n_pix
    dump = B * n_pix
    pix = torch.where(mask, pix, torch.full_like(pix, dump)).reshape(-1)
    r_flat = rng.reshape(-1)
    nearest = r_flat.new_full((dump + 1,), float("inf")).scatter_reduce(0, pix, r_flat, "amin", include_self=True)
    is_nearest = (r_flat == nearest[pix]) & (pix != dump)
    pix_n = torch.where(is_nearest, pix, torch.full_like(pix, dump))
    vals = torch.stack(
        [
            r_flat / max_range,
            xyz[..., 2].reshape(-1) * z_scale,
            intensity.reshape(-1) * intensity_scale,
            torch.ones_like(r_flat),
        ],
        dim=1,
    )
    img = vals.new_zeros(dump + 1, vals.shape[1])
    img = img.scatter_reduce(0, pix_n.unsqueeze(1).expand(-1, vals.shape[1]), vals, "amax", include_self=False)
    return img[:dump].reshape(B, rows, cols, -1).permute(0, 3, 1, 2).contiguous()


class RangeImageEncoder(nn.Module):
    """Range image -> CNN (convolutions circular along azimuth) -> GeM -> (B, out_dim) L2-normalized.

    forward(points (B, P, 4), points_valid (B, P) | None, origin (B, 3) | None) -> (B, out_dim).
    """

    def __init__(
        self,
        rows: int = 32,
        cols: int = 512,
        fov_deg=(-25.0, 15.0),
        max_range: float = 80.0,
        channels=(32, 64, 128),
        out_dim: int = 128,
        z_scale: float = 0.1,
        intensity_scale: float = 1.0,
        gem_p: float = 3.0,
    ):
        super().__init__()
        self.rows, self.cols = int(rows), int(cols)
        self.fov_deg = tuple(float(v) for v in fov_deg)
        self.max_range = float(max_range)
        self.z_scale, self.intensity_scale = float(z_scale), float(intensity_scale)
        layers: list[nn.Module] = []
        c_in = len(RANGE_IMAGE_CHANNELS)
        channels = [int(c) for c in channels] + [int(out_dim)]
        for i, c in enumerate(channels):
            layers += [PolarConv2d(c_in, c, 3, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            if i < len(channels) - 1:
                layers.append(nn.MaxPool2d(2) if min(self.rows, self.cols) >= 2 ** (i + 2) else nn.Identity())
            c_in = c
        self.cnn = nn.Sequential(*layers)
        self.pool = GeMAggregator(p=gem_p)
        self.out_dim = int(out_dim)

    def image(self, points, points_valid=None, origin=None) -> torch.Tensor:
        return range_image(
            points,
            points_valid,
            self.rows,
            self.cols,
            self.fov_deg,
            self.max_range,
            origin,
            self.z_scale,
            self.intensity_scale,
        )

    def forward(self, points, points_valid=None, origin=None) -> torch.Tensor:
        return F.normalize(self.pool(self.cnn(self.image(points, points_valid, origin))), dim=1)
