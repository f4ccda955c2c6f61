"""Relative yaw between two polar BEVs by phase correlation along sectors (docs/design.md).

Sign convention: entry k of :func:`phase_correlation` scores query[..., s] = reference[..., s + k],
i.e. the query rig yawed by +k * 2 pi / S relative to the reference. (The paper's Eq. 10 omits the
conjugate and its Eq. 12 does not normalize the cross-power spectrum; both are fixed here.)
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from bevpr.models.precision import as_fp32, fp32


class _SectorSpectrum(torch.autograd.Function):
    """``torch.fft.rfft(x, dim=-1)`` of a real (..., S) tensor, with a half-size backward.

    Autograd's rfft backward pads the gradient to the full S-point complex spectrum (a zero-filled
    complex tensor twice the half spectrum's size) and runs a full complex inverse FFT. For real x the
    adjoint is ``irfft(g * w, n=S)`` unnormalized, with w = 1 at the DC (and, S even, the Nyquist) bin
    and 1/2 elsewhere: irfft doubles the bins it mirrors and ignores the imaginary part of the two
    self-conjugate ones, which is what the real part of the full adjoint does.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.n = x.shape[-1]
        return torch.fft.rfft(x, dim=-1)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        n = ctx.n
        weight = torch.full((grad.shape[-1],), 0.5, dtype=grad.real.dtype, device=grad.device)
        weight[0] = 1.0
        if n % 2 == 0:
            weight[-1] = 1.0
        return torch.fft.irfft(grad * weight, n=n, dim=-1, norm="forward")


def sector_spectrum(x: torch.Tensor) -> torch.Tensor:
    """(..., S) real -> (..., S // 2 + 1) complex: the DFT along sectors, ``torch.fft.rfft`` unnormalized."""
    return _SectorSpectrum.apply(x)


def phase_correlation(query: torch.Tensor, reference: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Phase correlation of polar BEVs (B, C, R, S) -> (B, S) real scores, peak 1 for an exact shift.

    The cross-power spectrum conj(Q) * Ref along sectors is summed over channels and rings, divided by
    its magnitude, and inverse-transformed.
    """
    if query.shape != reference.shape:
        raise ValueError(f"phase_correlation: shapes differ, {tuple(query.shape)} vs {tuple(reference.shape)}")
    with fp32(query.device):  # fp32 whatever the model's precision (the yaw's softmax too)
        S = query.shape[-1]
        # real input: the half spectrum (rfft) carries everything; irfft restores the S real scores
        q = sector_spectrum(as_fp32(query))
        r = sector_spectrum(as_fp32(reference))
        cross = (torch.conj(q) * r).sum(dim=(1, 2))  # (B, S // 2 + 1)
        cross = cross / (cross.abs() + eps)
        return torch.fft.irfft(cross, n=S, dim=-1)


def phase_correlation_pairs(
    polar: torch.Tensor, query: torch.Tensor, reference: torch.Tensor, eps: float = 1e-8
) -> torch.Tensor:
    """:func:`phase_correlation` of pairs (polar[query[k]], polar[reference[k]]) of one batch, (K, S).

    Same result as ``phase_correlation(polar[query], polar[reference])``, but the sector spectrum of
    each BEV is computed once and the pairs index the (half-size) spectra: a training batch of
    positives pairs every BEV with another, so this halves the FFTs and drops two full-size gathers
    (and their scatter in backward).
    """
    with fp32(polar.device):
        S = polar.shape[-1]
        spec = sector_spectrum(as_fp32(polar))  # (B, C, R, S // 2 + 1)
        q = spec if torch.equal(query, torch.arange(len(polar), device=query.device)) else spec[query]
        cross = (torch.conj(q) * spec[reference]).sum(dim=(1, 2))
        cross = cross / (cross.abs() + eps)
        return torch.fft.irfft(cross, n=S, dim=-1)


def estimate_yaw(query: torch.Tensor, reference: torch.Tensor, refine: bool = True) -> torch.Tensor:
    """Yaw of the query rig relative to the reference (B,) radians in (-pi, pi].

    Argmax of :func:`phase_correlation`, optionally refined to sub-bin precision by a parabola through
    the peak and its two circular neighbours.
    """
    corr = phase_correlation(query, reference)
    S = corr.shape[-1]
    k = corr.argmax(dim=-1)
    shift = k.to(corr.dtype)
    if refine:
        idx = torch.arange(corr.shape[0], device=corr.device)
        c0 = corr[idx, k]
        cm = corr[idx, (k - 1) % S]
        cp = corr[idx, (k + 1) % S]
        denom = cm - 2 * c0 + cp
        delta = torch.where(denom.abs() > 1e-9, 0.5 * (cm - cp) / denom, torch.zeros_like(denom))
        shift = shift + delta.clamp(-0.5, 0.5)
    shift = torch.remainder(shift, S)
    shift = torch.where(shift > S / 2, shift - S, shift)
    return shift * (2 * math.pi / S)


def yaw_bins(relative_yaw: torch.Tensor, num_sectors: int) -> torch.Tensor:
    """Ground-truth bin (B,) long in [0, S) nearest to a relative yaw (radians) of query vs reference."""
    return torch.remainder(torch.round(relative_yaw * num_sectors / (2 * math.pi)), num_sectors).long()


class YawHead(nn.Module):
    """Training head: logits = W * phase_correlation (softmax gives p(yaw)); W a learnable temperature.

    A scalar bias would cancel in the softmax, so there is none. The loss is KL(one-hot || p), i.e.
    cross-entropy against the ground-truth bin (:meth:`loss`).
    """

    def __init__(self, init_temperature: float = 10.0):
        super().__init__()
        self.temperature = nn.Parameter(torch.tensor(float(init_temperature)))

    def forward(self, query_polar: torch.Tensor, reference_polar: torch.Tensor) -> torch.Tensor:
        """(B, C, R, S) x 2 -> logits (B, S), fp32."""
        return self.temperature.float() * phase_correlation(query_polar, reference_polar)

    def pair_logits(self, polar: torch.Tensor, query: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """Logits (K, S) of pairs of one batch of polar BEVs (B, C, R, S): see :func:`phase_correlation_pairs`."""
        return self.temperature.float() * phase_correlation_pairs(polar, query, reference)

    def loss(
        self, query_polar: torch.Tensor, reference_polar: torch.Tensor, relative_yaw: torch.Tensor
    ) -> torch.Tensor:
        """Mean cross-entropy over pairs; ``relative_yaw`` (B,) radians = yaw(query) - yaw(reference)."""
        logits = self(query_polar, reference_polar)
        return F.cross_entropy(logits, yaw_bins(relative_yaw, logits.shape[-1]).to(logits.device))
