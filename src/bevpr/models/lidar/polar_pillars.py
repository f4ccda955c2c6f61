"""``lidar=polar_pillars``: a pure-PyTorch cylindrical pillar encoder (trains on CPU).

points (B, P, 4) body frame -> cylindrical coordinates on the visual polar grid -> per-point MLP (with
the point's offsets within its cell and from the cell's point mean) -> scatter-max into (height, ring,
sector) cells (``torch.scatter_reduce``, batched, no Python loop over points; padded, non-finite and
out-of-range points masked) -> height compression (the H height slices stacked as channels, a 1x1 conv)
-> polar convolutions with circular padding along sectors -> polar BEV (B, out_channels, R, S).

The polar grid is exactly the visual one (same R, S, radius ``data.bev_range``, body frame, sector 0 at
body +x, counter-clockwise): the image and LiDAR BEVs concatenate cell by cell.
"""

from __future__ import annotations

import torch
from torch import nn

from bevpr.models.layers import PolarConv2d
from bevpr.models.lidar.cylindrical import (
    POINT_FEATURES,
    cylindrical_point_features,
    make_grid,
    occupied_cells,
    scatter_max_compact,
    to_dense_channels_first,
)


def polar_block(in_channels: int, out_channels: int, kernel_size: int = 3) -> nn.Sequential:
    """PolarConv2d (circular along sectors) + BatchNorm + ReLU: commutes with integer sector rolls."""
    return nn.Sequential(
        PolarConv2d(in_channels, out_channels, kernel_size, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class PolarPillarsEncoder(nn.Module):
    """LiDAR points -> polar BEV (B, out_channels, R, S) on the visual polar grid.

    Args:
        num_rings, num_sectors: the polar grid (``model.num_rings``, ``model.num_sectors``).
        bev_range: radius of the polar disc, metres (``data.bev_range``).
        z_range: [low, high] heights in the body frame, metres (``data.z_range``); points outside are ignored.
        num_heights: height bins of the cylinder before height compression.
        point_channels: widths of the per-point MLP (the last is the per-cell feature size C).
        out_channels: channels of the output polar BEV (128 in the paper's fusion).
        hidden_channels: width of the height compression and of the 3x3 polar blocks (a 1x1 conv then
            expands to ``out_channels``: 3x3 convs at 128 channels on a 40 x 120 grid dominate a CPU step).
        num_blocks: 3x3 polar conv blocks after height compression.
        intensity_scale: multiplies the intensity channel (datasets store 0..1 or 0..255).

    forward(points (B, P, 4), points_valid (B, P) bool | None) -> (B, out_channels, R, S).
    Attributes: ``out_channels``, ``num_rings``, ``num_sectors``, ``grid``.
    """

    input = "points"

    def __init__(
        self,
        num_rings: int = 40,
        num_sectors: int = 120,
        bev_range: float = 32.0,
        z_range=(0.0, 8.0),
        num_heights: int = 8,
        point_channels=(16, 32),
        out_channels: int = 128,
        hidden_channels: int = 64,
        num_blocks: int = 1,
        intensity_scale: float = 1.0,
    ):
        super().__init__()
        self.grid = make_grid(num_rings, num_sectors, num_heights, bev_range, z_range)
        self.num_rings, self.num_sectors, self.num_heights = self.grid.num_rings, self.grid.num_sectors, num_heights
        self.out_channels = int(out_channels)
        self.intensity_scale = float(intensity_scale)
        point_channels = [int(c) for c in point_channels]
        if not point_channels:
            raise ValueError("PolarPillarsEncoder: point_channels must name at least one MLP width")
        layers: list[nn.Module] = []
        c_in = len(POINT_FEATURES) + 3  # + offsets from the cell's point mean
        for c in point_channels:
            layers += [nn.Linear(c_in, c), nn.LayerNorm(c), nn.ReLU(inplace=True)]
            c_in = c
        self.point_mlp = nn.Sequential(*layers)
        self.cell_channels = c_in + 1  # + log(1 + points in the cell)
        hidden = int(hidden_channels)
        self.compress = polar_block(self.cell_channels * num_heights, hidden, kernel_size=1)
        self.blocks = nn.Sequential(
            *[polar_block(hidden, hidden) for _ in range(num_blocks)],
            polar_block(hidden, self.out_channels, kernel_size=1),
        )

    def scatter(self, points: torch.Tensor, points_valid: torch.Tensor | None = None) -> torch.Tensor:
        """The parameter-light part: points -> per-cell features (B, C_cell, H, R, S), 0 where empty.

        Only the valid points go through the MLP, and only the occupied cells are reduced (a compact
        scatter-max over ``torch.unique`` cell ids), then written channels-first into the dense grid.
        Equivariant: rolling sectors of the output == rotating the cloud by whole sectors (tested).
        """
        grid = self.grid
        B = points.shape[0]
        H, R, S = grid.num_heights, grid.num_rings, grid.num_sectors
        feats, cell, mask = cylindrical_point_features(points, points_valid, grid, self.intensity_scale)
        occupied, inverse = occupied_cells(cell, mask, grid.num_cells)
        f = feats[mask]  # (M, F)
        n = occupied.numel()
        count = f.new_zeros(n).index_add(0, inverse, torch.ones_like(f[:, 0]))
        offsets = f[:, 3:6]  # ring, sector, height offsets within the cell
        mean = f.new_zeros(n, 3).index_add(0, inverse, offsets) / count.clamp(min=1.0).unsqueeze(1)
        x = self.point_mlp(torch.cat([f, offsets - mean[inverse]], dim=1))  # (M, C)
        pooled = scatter_max_compact(x, inverse, n)
        rows = torch.cat([pooled, torch.log1p(count).unsqueeze(1)], dim=1)  # (N, C + 1)
        dense = to_dense_channels_first(rows, occupied, B, grid.num_cells)  # (B, C + 1, H * R * S)
        return dense.view(B, self.cell_channels, H, R, S)

    def forward(self, points: torch.Tensor, points_valid: torch.Tensor | None = None) -> torch.Tensor:
        cells = self.scatter(points, points_valid)  # (B, C, H, R, S)
        B, C, H, R, S = cells.shape
        bev = self.compress(cells.view(B, C * H, R, S))  # height compression
        return self.blocks(bev)
