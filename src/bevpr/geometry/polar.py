"""Cartesian and polar BEV grids (docs/design.md conventions).

Cartesian BEV (B, C, X, Y): row i grows with +x (forward), column j with +y (left); cell centres at
-r + (i + 0.5) * 2r / X for ``bev_range`` r metres each side.

Polar BEV (B, C, R, S): ring k covers radii [k, k+1) * r / R (ring 0 nearest the origin); sector s
covers bearings [s, s+1) * 2 pi / S counter-clockwise from body +x, centre (s + 0.5) * 2 pi / S; no
duplicated seam column. A rig yawed by +alpha sees the scene shifted by -alpha S / (2 pi) sectors.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def cartesian_cell_centres(num_cells: int, bev_range: float) -> torch.Tensor:
    """Centres (num_cells,) in metres of one Cartesian BEV axis spanning [-r, r]."""
    step = 2.0 * bev_range / num_cells
    return -bev_range + (torch.arange(num_cells, dtype=torch.float64) + 0.5) * step


def polar_cell_centres(num_rings: int, num_sectors: int, bev_range: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Ring-centre radii (R,) in metres and sector-centre bearings (S,) in radians."""
    radii = (torch.arange(num_rings, dtype=torch.float64) + 0.5) * bev_range / num_rings
    bearings = (torch.arange(num_sectors, dtype=torch.float64) + 0.5) * 2.0 * math.pi / num_sectors
    return radii, bearings


def polar_sampling_grid(num_rings: int, num_sectors: int) -> torch.Tensor:
    """grid_sample grid (1, R, S, 2) that reads a Cartesian BEV (X, Y) at polar cell centres.

    The Cartesian tensor's last dim (Y, columns, +y left) is grid_sample's x; its rows (+x forward)
    are grid_sample's y. Normalized coordinates use align_corners=False, so +-1 are the outer edges
    at +-r: a point (px, py) in units of r maps to (x_norm, y_norm) = (py, px).
    """
    radii, bearings = polar_cell_centres(num_rings, num_sectors, 1.0)
    rr, bb = torch.meshgrid(radii, bearings, indexing="ij")
    px = rr * torch.cos(bb)  # forward, in units of bev_range
    py = rr * torch.sin(bb)  # left
    return torch.stack([py, px], dim=-1).unsqueeze(0).float()


_GRID_CACHE: dict[tuple[int, int, torch.device, torch.dtype], torch.Tensor] = {}


def cartesian_to_polar(bev: torch.Tensor, num_rings: int, num_sectors: int) -> torch.Tensor:
    """Resample a Cartesian BEV (B, C, X, Y) into a polar BEV (B, C, R, S), bilinear.

    The polar disc is the one inscribed in the square (radius = ``bev_range``). The sampling grid is
    computed once per (R, S, device, dtype) and cached: it never changes between steps.
    """
    key = (num_rings, num_sectors, bev.device, bev.dtype)
    grid = _GRID_CACHE.get(key)
    if grid is None:
        # a normal tensor even when first needed under torch.inference_mode (localization): an inference
        # tensor in the cache would make every later training step's backward fail
        with torch.inference_mode(False):
            grid = polar_sampling_grid(num_rings, num_sectors).to(device=bev.device, dtype=bev.dtype)
        _GRID_CACHE[key] = grid
    grid = grid.expand(bev.shape[0], -1, -1, -1)
    return F.grid_sample(bev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def points_to_polar_cells(
    xy: torch.Tensor, num_rings: int, num_sectors: int, bev_range: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Polar cell indices of body-frame points.

    Args:
        xy: (..., 2) x forward, y left, metres.
    Returns:
        ring (..., ) long, sector (..., ) long, inside (..., ) bool (radius < bev_range).
    """
    radius = torch.linalg.norm(xy, dim=-1)
    bearing = torch.remainder(torch.atan2(xy[..., 1], xy[..., 0]), 2.0 * math.pi)
    ring = torch.floor(radius * num_rings / bev_range).long()
    sector = torch.floor(bearing * num_sectors / (2.0 * math.pi)).long().clamp_(0, num_sectors - 1)
    inside = ring < num_rings
    return ring.clamp(max=num_rings - 1), sector, inside
