"""Losses: triplet margin loss averaged over non-zero triplets; yaw cross-entropy."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from bevpr.training.mining import MinedTriplets


def triplet_margin_loss(mined: MinedTriplets, margin: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """mean over triplets with non-zero loss of max(d(a, p) - d(a, n) + margin, 0).

    Returns ``(loss, active_share)``: the loss (0 with a graph when no triplet is active) and the
    share of valid triplets whose loss is non-zero.
    """
    per = F.relu(mined.pos_dist - mined.neg_dist + margin)
    per = per[mined.valid]
    if per.numel() == 0:
        zero = mined.pos_dist.sum() * 0.0
        return zero, torch.zeros((), device=zero.device)
    active = per > 0
    n_active = active.sum()
    loss = per.sum() / n_active.clamp(min=1)
    return loss, n_active.float() / per.numel()


def yaw_cross_entropy(logits: torch.Tensor, target_bins: torch.Tensor) -> torch.Tensor:
    """KL(one-hot || softmax(logits)) = cross-entropy with the ground-truth bin, mean over pairs."""
    return F.cross_entropy(logits, target_bins.long())
