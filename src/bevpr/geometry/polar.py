"""Cartesian and polar BEV grids (docs/design.md conventions).

Cartesian BEV (B, C, X, Y): row i grows with +x (forward), column j with +y (left); cell centres at
-r + (i + 0.5) * 2r / X for ``bev_range`` r metres each side.

Polar BEV (B, C, R, S): ring k covers radii [k, k+1) * r / R (ring 0 nearest the origin); sector s
covers bearings [s, s+1) * 2 pi / S counter-clockwise from body +x, centre (s + 0.5) * 2 pi / S; no
duplicated seam column. A rig yawed by +alpha sees the scene shifted by -alpha S / (2 pi) sectors.
"""

from __future__ import annotations

import math
import warnings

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


def polar_resampling_matrix(num_rings: int, num_sectors: int, height: int, width: int) -> torch.Tensor:
    """The bilinear resampling of :func:`cartesian_to_polar` as a sparse matrix, (R * S, H * W) float64 COO.

    Row ``r * S + s`` holds the weights with which ``grid_sample(bev, polar_sampling_grid(R, S),
    mode="bilinear", padding_mode="zeros", align_corners=False)`` reads polar cell (r, s) from a
    Cartesian BEV of H x W cells (column ``i * W + j`` for row i, column j). Taps outside the grid are
    dropped, which is the zero padding. At most 4 entries a row.
    """
    grid = polar_sampling_grid(num_rings, num_sectors).double().reshape(-1, 2)  # (R*S, 2): (x_norm, y_norm)
    # grid_sample's unnormalization for align_corners=False: -1 and +1 are the outer edges of the grid
    col = ((grid[:, 0] + 1.0) * width - 1.0) / 2.0
    row = ((grid[:, 1] + 1.0) * height - 1.0) / 2.0
    col0, row0 = col.floor(), row.floor()
    taps_col = torch.stack([col0, col0 + 1, col0, col0 + 1], dim=1)  # (R*S, 4)
    taps_row = torch.stack([row0, row0, row0 + 1, row0 + 1], dim=1)
    weights = (1.0 - (col[:, None] - taps_col).abs()) * (1.0 - (row[:, None] - taps_row).abs())
    inside = (taps_col >= 0) & (taps_col < width) & (taps_row >= 0) & (taps_row < height) & (weights > 0)
    out_index = torch.arange(grid.shape[0])[:, None].expand_as(taps_col)
    in_index = (taps_row * width + taps_col).long()
    index = torch.stack([out_index[inside], in_index[inside]])
    size = (grid.shape[0], height * width)
    return torch.sparse_coo_tensor(index, weights[inside], size, check_invariants=True).coalesce()


_GRID_CACHE: dict[tuple[int, int, torch.device, torch.dtype], torch.Tensor] = {}
_MATRIX_CACHE: dict[tuple[int, int, int, int, torch.device, torch.dtype], torch.Tensor] = {}


def _resampling_matrix_t(
    num_rings: int, num_sectors: int, height: int, width: int, device: torch.device, dtype: torch.dtype
) -> torch.Tensor:
    """M^T (H*W, R*S) of :func:`polar_resampling_matrix` in CSR, cached per grid, device and dtype."""
    key = (num_rings, num_sectors, height, width, device, dtype)
    matrix_t = _MATRIX_CACHE.get(key)
    if matrix_t is None:
        # a normal tensor even when first needed under inference mode (see the grid cache below)
        with torch.inference_mode(False), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state")
            matrix = polar_resampling_matrix(num_rings, num_sectors, height, width)
            matrix_t = matrix.t().coalesce().to(device=device, dtype=dtype).to_sparse_csr()
        _MATRIX_CACHE[key] = matrix_t
    return matrix_t


def cartesian_to_polar(bev: torch.Tensor, num_rings: int, num_sectors: int) -> torch.Tensor:
    """Resample a Cartesian BEV (B, C, X, Y) into a polar BEV (B, C, R, S), bilinear.

    The polar disc is the one inscribed in the square (radius = ``bev_range``). Every device and dtype
    gives ``grid_sample``'s values (align_corners=False, zero padding) on the grid of
    :func:`polar_sampling_grid`, cached per (R, S, device, dtype).

    On the CPU, in fp32 and fp64, the same weights are applied as a cached sparse matrix
    (:func:`polar_resampling_matrix`) instead. Why: the map never changes, and ``grid_sample``'s CPU
    backward scatters every tap again. The profile of the default training step had put
    ``grid_sampler_2d_backward`` at 95 ms of the step's 1.9 s of CPU time; for a 16-place batch of 128 x 32
    x 32 into 40 x 120, forward + backward went from 120 to 61 ms on a 2-core AMD EPYC of family 23
    (``experiments/bench_polar_yaw.py``; docs/performance.md, "Fourth round").
    """
    if bev.device.type == "cpu" and bev.dtype in (torch.float32, torch.float64):
        B, C, H, W = bev.shape
        matrix_t = _resampling_matrix_t(num_rings, num_sectors, H, W, bev.device, bev.dtype)
        # (B*C, H*W) @ (H*W, R*S): dense @ CSR writes the polar BEV contiguous, and autograd's backward
        # is grad @ M, another dense @ sparse product
        return (bev.reshape(B * C, H * W) @ matrix_t).reshape(B, C, num_rings, num_sectors)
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
