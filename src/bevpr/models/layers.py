"""Small layers shared by polar-BEV modules."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class PolarConv2d(nn.Conv2d):
    """Conv2d on a polar BEV (B, C, R, S): circular padding along sectors (the 0/2pi seam is
    continuous), zero padding along rings. Stride must be 1 along sectors to keep rotations exact
    integer sector shifts.

    Where the layer narrows the channels a lot (``out_channels * k * k <= in_channels``, e.g. the DFT
    head's 128 -> 1 reduction), the convolution is computed as one GEMM to the ``out * k * k`` per-tap
    maps followed by k * k shifted sums of those thin maps: the same linear map (equal to float
    rounding), without the padded copy of the wide input, and about 2.5x faster forward + backward on
    CPU than oneDNN's convolution with one output channel (``experiments/bench_train_step.py``).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bias: bool = True):
        # zero padding along rings inside the convolution; only the circular sector padding is a copy
        super().__init__(in_channels, out_channels, kernel_size, padding=(kernel_size // 2, 0), bias=bias)
        self.pad = kernel_size // 2
        k = self.kernel_size[0] * self.kernel_size[1]
        self.tap_sums = out_channels * k <= in_channels and self.groups == 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.tap_sums:
            return self._tap_sums(x)
        if self.pad:
            x = F.pad(x, (self.pad, self.pad, 0, 0), mode="circular")
        return super().forward(x)

    def _tap_sums(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, R, S) -> (B, O, R, S): out[r, s] = b + sum_{i, j} W[:, :, i, j] x[r + i - p, s + j - p]."""
        B, C, R, S = x.shape
        O, _, kh, kw = self.weight.shape
        w = self.weight.to(x.dtype).permute(2, 3, 0, 1).reshape(kh * kw * O, C)
        # bmm with the weight broadcast, not matmul: matmul folds the batch into one GEMM whose weight gradient
        # is X^T (C x B*R*S, a transposed copy of the wide input) @ G with 9 columns, 2x slower forward + backward
        z = torch.bmm(w.expand(B, -1, -1), x.reshape(B, C, R * S)).view(B, kh, kw, O, R, S)  # per-tap thin maps
        out = (
            x.new_zeros(B, O, R, S) if self.bias is None else self.bias.to(x.dtype).view(1, O, 1, 1).repeat(B, 1, R, S)
        )
        for i in range(kh):  # k * k taps of the kernel (not a loop over data)
            di = i - kh // 2  # ring offset: zero padding, rows that fall outside add nothing
            dst, src = slice(max(-di, 0), R - max(di, 0)), slice(max(di, 0), R - max(-di, 0))
            for j in range(kw):
                tap = torch.roll(z[:, i, j], shifts=kw // 2 - j, dims=-1)  # circular along sectors
                out[:, :, dst] += tap[:, :, src]
        return out
