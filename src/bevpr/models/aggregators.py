"""Aggregators: a feature map or polar BEV -> an L2-normalized place descriptor.

- :class:`GeMAggregator` / :class:`GeMHead`: generalized-mean pooling over cells or pixels.
- :class:`DFTAggregator` / :class:`DFTHead`: 2D DFT magnitude of a polar BEV, centred low-frequency
  crop. The magnitude is exactly invariant to circular shifts along sectors (a yaw of the rig by a
  whole number of sectors), which is where the descriptor's rotation invariance comes from.

All of them compute in fp32 with autocast off (``x.float()``), whatever the model's precision: the
pooling powers, the channel reduction and the FFT are where bf16 rounding would cost invariance or
retrieval accuracy, and they are a small share of the step.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from bevpr.models.layers import PolarConv2d
from bevpr.models.precision import as_fp32, fp32


class GeMAggregator(nn.Module):
    """Generalized mean over the spatial dims: (B, C, H, W) -> (B, C). ``p`` = 1 is average, large p max."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6, learn_p: bool = False):
        super().__init__()
        self.p = nn.Parameter(torch.tensor(float(p)), requires_grad=learn_p)
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with fp32(x.device):
            return as_fp32(x).clamp(min=self.eps).pow(self.p).mean(dim=(-2, -1)).pow(1.0 / self.p)


class GeMHead(nn.Module):
    """GeM pooling + L2 normalization: (B, C, H, W) -> (B, C). Works on a polar BEV (pooled over cells,
    so rotation invariant too) or an image feature map (panorama)."""

    def __init__(self, in_channels: int, p: float = 3.0, learn_p: bool = False):
        super().__init__()
        self.in_channels = in_channels
        self.out_dim = in_channels
        self.pool = GeMAggregator(p=p, learn_p=learn_p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.in_channels:
            raise ValueError(f"GeMHead expects {self.in_channels} channels, got input of shape {tuple(x.shape)}")
        return F.normalize(self.pool(x), dim=1)  # pool returns fp32


def dft_magnitude(x: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """|FFT2| over the last two dims with the zero frequency moved to index (n // 2), (B, C, R, S) real.

    sqrt(re^2 + im^2 + eps) instead of abs() keeps the gradient finite where the spectrum vanishes.
    """
    spec = torch.fft.fft2(x, norm="ortho")
    mag = torch.sqrt(spec.real.square() + spec.imag.square() + eps)
    return torch.fft.fftshift(mag, dim=(-2, -1))


class DFTAggregator(nn.Module):
    """Polar BEV (B, C, R, S) -> (B, C * crop * crop): DFT magnitude, fftshift, centred crop, L2-normalized.

    The crop keeps frequencies [n//2 - crop//2, n//2 + crop//2) of each axis (the lowest ones).
    """

    def __init__(self, crop: int = 16, normalize: bool = True):
        super().__init__()
        self.crop = crop
        self.normalize = normalize

    def spectrum(self, polar: torch.Tensor) -> torch.Tensor:
        """(B, C, R, S) -> (B, C * crop * crop) fp32: the cropped magnitude, not normalized."""
        R, S = polar.shape[-2:]
        if R < self.crop or S < self.crop:
            raise ValueError(
                f"DFTAggregator(crop={self.crop}) needs a polar BEV of at least {self.crop}x{self.crop}, got {R}x{S}"
            )
        with fp32(polar.device):
            mag = dft_magnitude(as_fp32(polar))
        r0, s0 = R // 2 - self.crop // 2, S // 2 - self.crop // 2
        return mag[..., r0 : r0 + self.crop, s0 : s0 + self.crop].flatten(1)

    def forward(self, polar: torch.Tensor) -> torch.Tensor:
        desc = self.spectrum(polar)
        return F.normalize(desc, dim=1) if self.normalize else desc


class SpectrumCentring(nn.Module):
    """Subtract the mean magnitude spectrum before the L2 normalization: (B, D) -> (B, D), fp32.

    Why: a magnitude spectrum is nonnegative, and every place shares a large common part (the DC term, the
    rings' mean profile, the rig's coverage pattern, whose magnitude no yaw changes). Normalized, that part
    makes all descriptors nearly parallel (mined L2 distances 0.02-0.05 at random init), and batch-hard mining then
    rewards growing it: shrinking every distance by the same factor lowers d(a, p) - d(a, n) while the
    hardest positive is farther than the hardest negative. Some seeds of the 3-epoch recipe ended there,
    with nearly all of the descriptor's energy in the DC term (docs/design.md, "Spectrum centring").
    Subtracting the mean spectrum removes that part.

    Training subtracts the batch mean (with its gradient, as batch normalization does) and tracks a running
    mean (``momentum``; the first batch sets it); evaluation subtracts the running mean. The mean is one
    fixed vector, so rotation invariance stays exact, and it is point symmetric like every magnitude
    spectrum, so :mod:`bevpr.inference.packing` still applies. An untrained module (no batch seen) subtracts
    zero.
    """

    def __init__(self, dim: int, momentum: float = 0.1):
        super().__init__()
        if not 0.0 < momentum <= 1.0:
            raise ValueError(f"SpectrumCentring: momentum must be in (0, 1], got {momentum}")
        self.momentum = momentum
        self.register_buffer("running_mean", torch.zeros(dim))
        self.register_buffer("batches_seen", torch.zeros((), dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return x - self.running_mean
        if len(x) < 2:
            raise ValueError(
                f"SpectrumCentring: training needs at least 2 places per batch to centre on, got {len(x)} "
                "(datamodule.batch_size, or model.spectrum_centring=false)"
            )
        mean = x.mean(dim=0)
        with torch.no_grad():
            m = 1.0 if int(self.batches_seen) == 0 else self.momentum
            self.running_mean.lerp_(mean.detach(), m)
            self.batches_seen += 1
        return x - mean


class DFTHead(nn.Module):
    """Channel reduction (3x3 conv, circular along sectors), :class:`DFTAggregator`'s cropped magnitude,
    optionally :class:`SpectrumCentring`, then the L2 normalization.

    (B, in_channels, R, S) -> (B, reduced_channels * crop * crop). The reduction is a single linear conv
    (as in the paper), so it commutes with sector shifts and the descriptor stays exactly invariant.
    ``centre=False`` is the paper's head; the default recipe (conf/aggregator/dft.yaml) centres.
    """

    def __init__(
        self,
        in_channels: int,
        reduced_channels: int = 1,
        crop: int = 16,
        kernel_size: int = 3,
        centre: bool = False,
        centre_momentum: float = 0.1,
    ):
        super().__init__()
        self.in_channels = in_channels
        self.reduce = PolarConv2d(in_channels, reduced_channels, kernel_size)
        self.dft = DFTAggregator(crop=crop)
        self.out_dim = reduced_channels * crop * crop
        self.centring = SpectrumCentring(self.out_dim, centre_momentum) if centre else None

    def forward(self, polar: torch.Tensor) -> torch.Tensor:
        if polar.shape[1] != self.in_channels:
            raise ValueError(
                f"DFTHead expects {self.in_channels} channels, got polar BEV of shape {tuple(polar.shape)}"
            )
        with fp32(polar.device):
            if self.centring is None:
                return self.dft(self.reduce(as_fp32(polar)))
            return F.normalize(self.centring(self.dft.spectrum(self.reduce(as_fp32(polar)))), dim=1)
