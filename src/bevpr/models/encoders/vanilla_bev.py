"""Vanilla BEV encoder (paper Sec. IV-B, Eq. 1): voxel centres projected into every view.

A fixed 3D grid centred on the body (X x Y cells over +-``bev_range``, ``num_heights`` slices of
``z_range``) is projected into every camera with the intrinsics of the images as given; image
features are read bilinearly (``grid_sample``, ``align_corners=False``), masked by visibility
(depth > eps, inside the image, ``image_valid``) and averaged over the views that see each voxel.
Convolutions then compress the height dimension into a Cartesian BEV (B, C_out, X, Y).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from bevpr.geometry.camera import pixels_to_grid
from bevpr.models.encoders.common import (
    average_over_views,
    check_bev_inputs,
    pillar_points,
    project_to_views,
    rebatch_visible,
    view_average_plan,
)
from bevpr.models.precision import as_fp32, fp32


class VanillaBEVEncoder(nn.Module):
    """Voxel-projection BEV encoder.

    Args:
        in_channels: channels C of the image features (the backbone's ``out_channels``).
        out_channels: channels of the Cartesian BEV.
        bev_range: half side r of the BEV square, metres.
        z_range: (z_min, z_max) heights of the voxel grid in the body frame, metres.
        grid_size: X = Y cells per side.
        num_heights: voxel slices N_z over ``z_range``.
        compress_kernel: kernel of the height-compressing conv (C * N_z -> out_channels).
        num_refine: further 3x3 conv blocks at ``out_channels``.

    ``forward(features (B, V, C, h, w), batch) -> (B, out_channels, X, Y)``.
    """

    input = "images"

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        bev_range: float,
        z_range: Sequence[float],
        grid_size: int = 32,
        num_heights: int = 8,
        compress_kernel: int = 3,
        num_refine: int = 1,
    ) -> None:
        super().__init__()
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.bev_range = float(bev_range)
        self.z_range = (float(z_range[0]), float(z_range[1]))
        self.grid_size = int(grid_size)
        self.num_heights = int(num_heights)
        # voxel index h * X * Y + i * Y + j; computed once, moves with the module, not saved
        self.register_buffer("voxels", self._voxel_centres(self.grid_size), persistent=False)
        pad = compress_kernel // 2
        layers: list[nn.Module] = [
            nn.Conv2d(self.in_channels * self.num_heights, self.out_channels, compress_kernel, padding=pad, bias=False),
            nn.InstanceNorm2d(self.out_channels, affine=True),
            nn.GELU(),
        ]
        for _ in range(num_refine):
            layers += [
                nn.Conv2d(self.out_channels, self.out_channels, 3, padding=1, bias=False),
                nn.InstanceNorm2d(self.out_channels, affine=True),
                nn.GELU(),
            ]
        self.compress = nn.Sequential(*layers)

    def at_grid(self, grid_size: int) -> VanillaBEVEncoder:
        """This encoder over a ``grid_size`` x ``grid_size`` grid of the same square (cells of
        ``2 bev_range / grid_size`` metres), sharing its weights (the same module objects, not copies).

        No learned parameter depends on the grid: the voxel centres are geometry and the layers are
        convolutions and per-channel norms. Metric pose uses it for a finer Cartesian BEV than the
        descriptor's (``pose.bev_grid_size``); the convolutions then span fewer metres than in training.
        """
        if int(grid_size) <= 0:
            raise ValueError(f"at_grid: grid_size must be a positive integer, got {grid_size!r}")
        finer = copy.copy(self)  # shallow: parameters and submodules are shared
        finer._buffers = dict(self._buffers)  # its own voxel buffer only
        finer.grid_size = int(grid_size)
        finer.register_buffer("voxels", self._voxel_centres(finer.grid_size).to(self.voxels), persistent=False)
        return finer

    def _voxel_centres(self, grid_size: int) -> torch.Tensor:
        """(N_z * X * Y, 3) float32 voxel centres (body frame, metres), index h * X * Y + i * Y + j."""
        voxels = pillar_points(grid_size, self.bev_range, self.z_range, self.num_heights)
        return voxels.permute(1, 0, 2).reshape(-1, 3).float()

    def sample_volume(self, features: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The geometric step before any learned layer (Eq. 1).

        Args:
            features: (B, V, C, h, w) image features of ``batch["images"]`` (any stride: the
                normalized sampling coordinates do not depend on the feature resolution).
            batch: ``intrinsics`` (B, V, 3, 3), ``T_body_cam`` (B, V, 4, 4), ``image_valid`` (B, V),
                ``images`` (for the image size H, W the intrinsics refer to).

        Returns:
            (B, C, N_z, X, Y): per voxel the mean of the features over the views that see it (0
            where none does). Only visible voxels are sampled (per-view gathering, vectorized), so
            memory holds one volume plus the visible samples, never V volumes. fp32, autocast off.
        """
        image_hw = check_bev_inputs(features, batch)
        with fp32(features.device):  # projection and bilinear sampling in fp32 whatever the precision
            return self._sample_volume(as_fp32(features), batch, image_hw)

    def _sample_volume(self, features, batch, image_hw) -> torch.Tensor:
        B, V, C, h, w = features.shape
        N = self.voxels.shape[0]
        uv, valid = project_to_views(self.voxels, batch, image_hw, features.dtype)  # (B,V,N,2), (B,V,N)
        index, _ = rebatch_visible(valid.view(B * V, N))  # (BV, L); padding rows get weight 0 below
        uv_sel = torch.gather(uv.view(B * V, N, 2), 1, index[..., None].expand(-1, -1, 2))
        grid = pixels_to_grid(uv_sel, image_hw).unsqueeze(1)  # (BV, 1, L, 2)
        samples = F.grid_sample(
            features.reshape(B * V, C, h, w), grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )  # (BV, C, 1, L)
        samples = samples.squeeze(2).transpose(1, 2).reshape(B * V * index.shape[1], C)  # (BV * L, C)
        acc = average_over_views(samples, view_average_plan(valid, index))  # (B * N, C)
        volume = acc.view(B, self.num_heights, self.grid_size, self.grid_size, C)
        return volume.permute(0, 4, 1, 2, 3)

    def forward(self, features: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, V, C, h, w) features -> Cartesian BEV (B, out_channels, X, Y)."""
        volume = self.sample_volume(features, batch)
        B = volume.shape[0]
        bev = volume.reshape(B, self.in_channels * self.num_heights, self.grid_size, self.grid_size)
        return self.compress(bev)
