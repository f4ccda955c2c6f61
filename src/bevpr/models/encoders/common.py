"""Helpers shared by the BEV encoders: grids of 3D points and per-view gathering of visible points.

Grid conventions (docs/design.md): Cartesian BEV (B, C, X, Y), row i grows with +x (forward), column j
with +y (left), cell centres at -r + (i + 0.5) * 2r / X; heights (body frame, metres) are the
centres of ``num_heights`` equal slices of ``z_range``. A BEV cell (i, j) is query / pillar index
q = i * Y + j; a voxel (h, i, j) is index h * X * Y + q.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F

from bevpr.data import keys
from bevpr.geometry.camera import project_points
from bevpr.geometry.polar import cartesian_cell_centres
from bevpr.models.precision import fp32

PROJECT_CHUNK = 1 << 18  # (view, point) pairs projected at once; bounds temporary memory only


def height_centres(z_range: Sequence[float], num_heights: int) -> torch.Tensor:
    """(num_heights,) float64 centres of equal slices of [z_min, z_max] (metres, body frame)."""
    z0, z1 = float(z_range[0]), float(z_range[1])
    if not z1 > z0 or num_heights < 1:
        raise ValueError(f"z_range must be increasing and num_heights >= 1, got {z_range}, {num_heights}")
    return z0 + (torch.arange(num_heights, dtype=torch.float64) + 0.5) * (z1 - z0) / num_heights


def pillar_points(grid_size: int, bev_range: float, z_range: Sequence[float], num_heights: int) -> torch.Tensor:
    """3D points (X * Y, num_heights, 3) float64, body frame: pillar q = i * Y + j, height h.

    Used as voxel centres (vanilla encoder) and as the height anchors of the BEV queries
    (deformable encoder); X = Y = ``grid_size`` cells over [-bev_range, bev_range].
    """
    xs = cartesian_cell_centres(grid_size, bev_range)
    zs = height_centres(z_range, num_heights)
    gx, gy, gz = torch.meshgrid(xs, xs, zs, indexing="ij")  # (X, Y, Nz)
    return torch.stack([gx, gy, gz], dim=-1).reshape(grid_size * grid_size, num_heights, 3)


def check_bev_inputs(features: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> tuple[int, int]:
    """Validate (B, V, C, h, w) features against the batch; return the image size (H, W)."""
    if features.dim() != 5:
        raise ValueError(f"BEV encoders take features (B, V, C, h, w), got shape {tuple(features.shape)}")
    B, V = features.shape[:2]
    for key, tail in ((keys.INTRINSICS, (3, 3)), (keys.T_BODY_CAM, (4, 4))):
        if key not in batch:
            raise KeyError(f"BEV encoders need batch[{key!r}]")
        if tuple(batch[key].shape) != (B, V, *tail):
            raise ValueError(f"batch[{key!r}] has shape {tuple(batch[key].shape)}, expected {(B, V, *tail)}")
    H, W = batch[keys.IMAGES].shape[-2:]
    return int(H), int(W)


def project_to_views(
    points: torch.Tensor, batch: Mapping[str, torch.Tensor], image_hw: tuple[int, int], dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project (N, 3) body points into every view; mask by ``image_valid``.

    Returns uv (B, V, N, 2) pixels of the images as given, and valid (B, V, N) bool: in front of the
    camera (depth > eps), inside the image and the view present. Always at least fp32, autocast off
    (a bf16 projection would move a point by up to a few pixels); ``dtype`` may raise it to fp64.
    """
    if dtype not in (torch.float32, torch.float64):
        dtype = torch.float32
    with fp32(points.device):
        return _project_to_views(points, batch, image_hw, dtype)


def _project_to_views(points, batch, image_hw, dtype):
    K = batch[keys.INTRINSICS].to(dtype)
    T = batch[keys.T_BODY_CAM].to(dtype)
    points = points.to(dtype)
    B, V = K.shape[:2]
    step = max(PROJECT_CHUNK // max(B * V, 1), 1)
    if points.shape[0] <= step:
        uv, _, valid = project_points(points, K, T, image_hw)
    else:  # bound the (B, V, N, 3) temporaries of the projection: project chunks of points
        uv = points.new_empty(B, V, points.shape[0], 2)
        valid = torch.empty(B, V, points.shape[0], dtype=torch.bool, device=points.device)
        for s in range(0, points.shape[0], step):
            uv[:, :, s : s + step], _, valid[:, :, s : s + step] = project_points(points[s : s + step], K, T, image_hw)
    image_valid = batch.get(keys.IMAGE_VALID)
    if image_valid is not None:
        valid = valid & image_valid.to(torch.bool)[:, :, None]
    return uv, valid


def rebatch_visible(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row, the indices of its True entries, padded to the longest row (BEVFormer rebatching).

    Vectorized (one stable sort, no Python loop): row r's true indices come first, in ascending
    order; padding repeats other indices and is flagged in ``keep``.

    Args:
        mask: (R, N) bool.
    Returns:
        index (R, L) long into N and keep (R, L) bool, L = max(1, max row count).
    """
    counts = mask.sum(-1)
    length = max(int(counts.max().item()) if mask.numel() else 0, 1)
    order = torch.sort((~mask).to(torch.uint8), dim=-1, stable=True).indices[:, :length]
    keep = torch.arange(length, device=mask.device)[None, :] < counts[:, None]
    return order, keep


def view_average_plan(seen: torch.Tensor, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """How to average rebatched per-view rows back onto the N points (mean over the views that see each).

    Args:
        seen: (B, V, N) bool, view v sees point n of sample b.
        index: (B * V, L) the rebatched point indices (:func:`rebatch_visible`, or all points); every
            seen point of a row must appear in it, each index at most once per row.
    Returns:
        rows (B * N, V) long into the flattened rebatched rows (B * V * L) and weights (B * N, V):
        1 / (number of views seeing the point) where seen, else 0 (min count 1). Use with
        :func:`average_over_views`.
    """
    B, V, N = seen.shape
    L = index.shape[1]
    slot = torch.zeros(B * V, N, dtype=torch.long, device=seen.device)
    slot.scatter_(1, index, torch.arange(B * V * L, device=seen.device).view(B * V, L))
    count = seen.sum(1, keepdim=True).clamp(min=1)
    weight = seen / count
    return slot.view(B, V, N).transpose(1, 2).reshape(B * N, V), weight.transpose(1, 2).reshape(B * N, V)


def average_over_views(rows: torch.Tensor, plan: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """(B * V * L, C) rebatched rows -> (B * N, C) weighted sums (one fused ``embedding_bag``; an
    ``index_add_`` scatter is about ten times slower on CPU)."""
    index, weight = plan
    return F.embedding_bag(index, rows, per_sample_weights=weight.to(rows.dtype), mode="sum")
