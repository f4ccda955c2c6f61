"""Small layers shared by polar-BEV modules."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class PolarConv2d(nn.Conv2d):
    """Conv2d on a polar BEV (B, C, R, S): circular padding along sectors (the 0/2pi seam is
    continuous), zero padding along rings. Stride must be 1 along sectors to keep rotations exact
    integer sector shifts.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bias: bool = True):
        # zero padding along rings inside the convolution; only the circular sector padding is a copy
        super().__init__(in_channels, out_channels, kernel_size, padding=(kernel_size // 2, 0), bias=bias)
        self.pad = kernel_size // 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.pad:
            x = F.pad(x, (self.pad, self.pad, 0, 0), mode="circular")
        return super().forward(x)
