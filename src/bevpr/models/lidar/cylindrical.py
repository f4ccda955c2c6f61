"""Cylindrical quantization of body-frame LiDAR points onto the visual polar grid, and scatter ops.

One convention for images and LiDAR (docs/design.md, "BEV grids"), via :func:`bevpr.geometry.polar.points_to_polar_cells`:
ring k covers radii [k, k+1) * r / R, sector s covers bearings [s, s+1) * 2 pi / S counter-clockwise from
body +x (atan2(y, x) in [0, 2 pi), no seam column), in the body frame (x forward, y left, z up), with
r = ``data.bev_range``. Height bin h covers z in z0 + [h, h+1) * (z1 - z0) / H for ``data.z_range`` (z0, z1).

Because the per-point features below depend only on (radius, z, intensity) and on offsets *within* the
cell, rotating a cloud by k sectors' worth of yaw moves every point to sector s + k with the same
features: the scattered grid is rolled by exactly k sectors (up to float rounding of the offsets).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from bevpr.geometry.polar import points_to_polar_cells

#: per-point feature channels produced by :func:`cylindrical_point_features`
POINT_FEATURES = (
    "radius",  # rho / bev_range, in [0, 1)
    "height",  # (z - z0) / (z1 - z0), in [0, 1)
    "intensity",  # intensity * intensity_scale
    "ring_offset",  # position within the ring, in [-0.5, 0.5) ring widths
    "sector_offset",  # position within the sector, in [-0.5, 0.5) sector widths
    "height_offset",  # position within the height bin, in [-0.5, 0.5) bin heights
    "tangential",  # signed distance from the sector's centre ray, in ring widths
)


@dataclass(frozen=True)
class PolarGrid:
    """The cylindrical grid: R rings x S sectors over radius ``bev_range``, H height bins over ``z_range``."""

    num_rings: int
    num_sectors: int
    num_heights: int
    bev_range: float
    z_range: tuple[float, float]

    def __post_init__(self):
        if self.num_rings < 1 or self.num_sectors < 1 or self.num_heights < 1:
            raise ValueError(f"PolarGrid needs positive sizes, got {self}")
        if not self.bev_range > 0:
            raise ValueError(f"PolarGrid: bev_range must be > 0 metres, got {self.bev_range}")
        if not self.z_range[1] > self.z_range[0]:
            raise ValueError(f"PolarGrid: z_range must be (low, high) with high > low, got {self.z_range}")

    @property
    def num_cells(self) -> int:
        return self.num_heights * self.num_rings * self.num_sectors


def make_grid(num_rings: int, num_sectors: int, num_heights: int, bev_range: float, z_range) -> PolarGrid:
    z = tuple(float(v) for v in z_range)
    if len(z) != 2:
        raise ValueError(f"z_range must be [low, high] metres, got {z_range}")
    return PolarGrid(int(num_rings), int(num_sectors), int(num_heights), float(bev_range), z)


def cylindrical_point_features(
    points: torch.Tensor,
    valid: torch.Tensor | None,
    grid: PolarGrid,
    intensity_scale: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point features and cell indices.

    Args:
        points: (B, P, 4) x, y, z, intensity in the body frame, metres.
        valid: (B, P) bool, or None (all valid).
        grid: the cylindrical grid.
    Returns:
        features (B, P, len(POINT_FEATURES)) float, zero for masked points (never NaN);
        cell (B, P) long: flat index (h * R + r) * S + s within one sample's grid;
        mask (B, P) bool: valid, finite, radius < bev_range and z in [z0, z1).
    """
    if points.ndim != 3 or points.shape[-1] < 3:
        raise ValueError(f"points must be (B, P, 4) x, y, z, intensity, got shape {tuple(points.shape)}")
    B, P = points.shape[:2]
    finite = torch.isfinite(points).all(dim=-1)
    mask = finite if valid is None else (finite & valid.to(torch.bool))
    # Replace masked points by a harmless in-grid dummy so no NaN/inf flows anywhere (even into backward).
    pts = torch.where(mask.unsqueeze(-1), points, points.new_zeros(()))
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    intensity = pts[..., 3] if pts.shape[-1] > 3 else torch.zeros_like(x)
    R, S, H = grid.num_rings, grid.num_sectors, grid.num_heights
    r_max = grid.bev_range
    z0, z1 = grid.z_range

    ring, sector, inside = points_to_polar_cells(pts[..., :2], R, S, r_max)
    rho = torch.sqrt(x * x + y * y)
    bearing = torch.remainder(torch.atan2(y, x), 2.0 * math.pi)
    zn = (z - z0) / (z1 - z0)
    height = torch.floor(zn * H).long()
    in_z = (height >= 0) & (height < H)
    mask = mask & inside & in_z
    height = height.clamp(0, H - 1)

    ring_f = rho * (R / r_max)
    sector_f = bearing * (S / (2.0 * math.pi))
    ring_off = ring_f - ring.to(ring_f.dtype) - 0.5
    sector_off = sector_f - sector.to(sector_f.dtype) - 0.5
    height_off = zn * H - height.to(zn.dtype) - 0.5
    # tangential offset from the sector's centre ray, metres, normalized by the ring width
    tangential = rho * torch.sin(sector_off * (2.0 * math.pi / S)) * (R / r_max)
    feats = torch.stack(
        [rho / r_max, zn, intensity * intensity_scale, ring_off, sector_off, height_off, tangential], dim=-1
    )
    feats = torch.where(mask.unsqueeze(-1), feats, feats.new_zeros(()))
    cell = (height * R + ring) * S + sector
    return feats, cell, mask


def scatter_max_cells(
    values: torch.Tensor, cell: torch.Tensor, mask: torch.Tensor, num_cells: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Scatter-max of per-point values into cells, batched, with torch ``scatter_reduce`` (no loop).

    Args:
        values: (B, P, C).
        cell: (B, P) long in [0, num_cells).
        mask: (B, P) bool; masked points are ignored.
    Returns:
        pooled (B, num_cells, C): the max over the points in each cell, 0 for empty cells;
        count (B, num_cells): number of points per cell (float).
    """
    B, P, C = values.shape
    flat = cell + torch.arange(B, device=cell.device).unsqueeze(1) * num_cells
    dump = B * num_cells  # one extra row collects the masked points, dropped afterwards
    flat = torch.where(mask, flat, torch.full_like(flat, dump)).reshape(-1)
    vals = values.reshape(B * P, C)
    out = vals.new_zeros(dump + 1, C)
    out = out.scatter_reduce(0, flat.unsqueeze(1).expand(-1, C), vals, reduce="amax", include_self=False)
    count = vals.new_zeros(dump + 1).index_add(0, flat, mask.reshape(-1).to(vals.dtype))
    return out[:dump].reshape(B, num_cells, C), count[:dump].reshape(B, num_cells)


def scatter_mean_cells(
    values: torch.Tensor, cell: torch.Tensor, mask: torch.Tensor, num_cells: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Like :func:`scatter_max_cells` with the mean: (B, num_cells, C) (0 when empty), count (B, num_cells)."""
    B, P, C = values.shape
    flat = cell + torch.arange(B, device=cell.device).unsqueeze(1) * num_cells
    dump = B * num_cells
    flat = torch.where(mask, flat, torch.full_like(flat, dump)).reshape(-1)
    vals = values.reshape(B * P, C) * mask.reshape(-1, 1).to(values.dtype)
    total = vals.new_zeros(dump + 1, C).index_add(0, flat, vals)
    count = vals.new_zeros(dump + 1).index_add(0, flat, mask.reshape(-1).to(vals.dtype))
    mean = total / count.clamp(min=1.0).unsqueeze(1)
    return mean[:dump].reshape(B, num_cells, C), count[:dump].reshape(B, num_cells)


def occupied_cells(cell: torch.Tensor, mask: torch.Tensor, num_cells: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The occupied cells of a batch, for compact (occupied-only) scatters.

    Args:
        cell: (B, P) long flat cell index within one sample; mask: (B, P) bool.
    Returns:
        occupied (N,) long: sorted flat indices b * num_cells + cell of the cells holding >= 1 point;
        inverse (M,) long: for each masked-in point, in ``mask``'s row-major order (the order of
        ``values[mask]``), its row in ``occupied``.
    """
    flat = (cell + torch.arange(cell.shape[0], device=cell.device).unsqueeze(1) * num_cells)[mask]
    occupied, inverse = torch.unique(flat, sorted=True, return_inverse=True)
    return occupied, inverse


def scatter_max_compact(values: torch.Tensor, inverse: torch.Tensor, num_occupied: int) -> torch.Tensor:
    """(M, C) point values -> (num_occupied, C) max per occupied cell (every row receives >= 1 point)."""
    C = values.shape[1]
    out = values.new_zeros(num_occupied, C)
    return out.scatter_reduce(0, inverse.unsqueeze(1).expand(-1, C), values, reduce="amax", include_self=False)


def to_dense_channels_first(
    rows: torch.Tensor, occupied: torch.Tensor, batch_size: int, num_cells: int
) -> torch.Tensor:
    """Occupied-cell rows (N, C) at flat indices ``occupied`` -> dense (B, C, num_cells), 0 elsewhere."""
    dense = rows.new_zeros(batch_size, rows.shape[1], num_cells)
    dense[occupied // num_cells, :, occupied % num_cells] = rows
    return dense
