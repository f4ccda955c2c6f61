"""A training-free Cartesian BEV of a LiDAR scan, for metric pose (``pose.bev_source=lidar``).

The learned visual BEV smears image features along camera rays, and part of it is a pattern tied to the
rig that correlates best at zero shift; its translation estimate has a floor well above the cell size
(docs/localization.md). A scan measures the geometry directly, so for models that take LiDAR input the
pose can be estimated on a raster of the scan instead, on the same square and conventions as the visual
BEV (docs/design.md): (B, 2, X, Y), rows along body +x (forward), columns along body +y (left), cells of
``2 r / X`` metres over [-r, r]. Channels:

0. ``log(1 + n)``, n the number of points above ``ground_z`` in the cell (walls, poles, vegetation);
1. the highest point's height above the body origin in the cell, metres (0 where the cell has none).

Points at or below ``ground_z`` (the road; the body origin is on the ground) are left out: their density
only falls with the range from the sensor, a pattern every scan shares about its own origin, which would
pull the correlation towards zero shift. The raster is then blurred by a Gaussian of ``blur_cells`` cells:
a scan's points are sparse, and the unblurred raster aliases in the polar resampling of the coarse yaw
(on synthetic scenes a 128-cell raster got the yaw wrong on 4 of 24 pairs without it, 0 of 24 with one
cell; tests/unit/test_lidar_bev.py).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def lidar_bev(
    points: torch.Tensor,
    valid: torch.Tensor | None,
    bev_range: float,
    grid_size: int,
    ground_z: float = 0.2,
    blur_cells: float = 1.0,
) -> torch.Tensor:
    """Raster of body-frame scans -> (B, 2, X, Y) float32, X = Y = ``grid_size`` (see the module docstring).

    Args:
        points: (B, P, >= 3) x forward, y left, z up in the body frame, metres (further columns ignored).
        valid: (B, P) bool mask of real points (padding False), or None (all real). Non-finite points
            are dropped too.
        bev_range: half side r of the square, metres.
        grid_size: cells per side.
        ground_z: points at or below this height (metres) are ground and left out.
        blur_cells: standard deviation of the Gaussian blur, cells (0: none).
    """
    if points.dim() != 3 or points.shape[-1] < 3:
        raise ValueError(f"lidar_bev: points must be (B, P, >= 3) x, y, z, got shape {tuple(points.shape)}")
    if int(grid_size) != grid_size or grid_size <= 0 or not bev_range > 0:
        raise ValueError(f"lidar_bev: needs grid_size > 0 and bev_range > 0, got {grid_size!r}, {bev_range!r}")
    B, P = points.shape[:2]
    G = int(grid_size)
    p = points[..., :3].float()
    keep = torch.isfinite(p).all(-1) & (p[..., 2] > ground_z)
    if valid is not None:
        keep &= valid.to(torch.bool)
    step = 2.0 * float(bev_range) / G
    i = torch.floor((p[..., 0] + bev_range) / step)
    j = torch.floor((p[..., 1] + bev_range) / step)
    keep &= (i >= 0) & (i < G) & (j >= 0) & (j < G)
    batch = torch.arange(B, device=p.device)[:, None].expand(B, P)
    flat = (batch * G * G + i.long() * G + j.long())[keep]  # cells of the kept points only, all in range
    z = p[..., 2][keep]
    count = torch.zeros(B * G * G, device=p.device).index_add_(0, flat, torch.ones_like(z))
    top = torch.zeros(B * G * G, device=p.device).scatter_reduce_(0, flat, z, reduce="amax", include_self=True)
    bev = torch.stack([torch.log1p(count).view(B, G, G), top.view(B, G, G)], dim=1)
    return gaussian_blur(bev, blur_cells)


def gaussian_blur(bev: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (B, C, X, Y) with standard deviation ``sigma`` cells (zero padding)."""
    if sigma <= 0:
        return bev
    half = max(1, math.ceil(2.0 * sigma))
    g = torch.exp(-0.5 * (torch.arange(-half, half + 1, device=bev.device, dtype=bev.dtype) / sigma) ** 2)
    g = g / g.sum()
    C = bev.shape[1]
    bev = F.conv2d(bev, g.view(1, 1, -1, 1).expand(C, 1, -1, 1), padding=(half, 0), groups=C)
    return F.conv2d(bev, g.view(1, 1, 1, -1).expand(C, 1, 1, -1), padding=(0, half), groups=C)
