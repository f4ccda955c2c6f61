"""Batch-hard triplet mining on a distance matrix (hardest positive, hardest negative per anchor)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


def pair_masks(
    positions: torch.Tensor, positive_radius: float, negative_radius: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Positive / negative masks (B, B) from planar positions (B, 2) in metres.

    Positive: distance <= ``positive_radius`` (the diagonal excluded). Negative: distance >
    ``negative_radius``. Pairs in between are neither.
    """
    d = torch.cdist(positions.double(), positions.double())
    eye = torch.eye(len(positions), dtype=torch.bool, device=positions.device)
    pos = (d <= positive_radius) & ~eye
    neg = d > negative_radius
    return pos, neg


@dataclass
class MinedTriplets:
    """Per anchor (B,): hardest positive / negative indices, their distances, and which anchors count."""

    positive: torch.Tensor
    negative: torch.Tensor
    pos_dist: torch.Tensor
    neg_dist: torch.Tensor
    valid: torch.Tensor  # (B,) bool: anchor has at least one positive and one negative


def batch_hard(dist: torch.Tensor, pos_mask: torch.Tensor, neg_mask: torch.Tensor) -> MinedTriplets:
    """For each anchor: the positive at the largest and the negative at the smallest distance.

    Args:
        dist: (B, B) descriptor distances (differentiable).
        pos_mask, neg_mask: (B, B) bool.
    """
    if dist.shape[0] != dist.shape[1] or pos_mask.shape != dist.shape or neg_mask.shape != dist.shape:
        raise ValueError(f"batch_hard: expected square matching shapes, got {dist.shape}, {pos_mask.shape}")
    big = torch.finfo(dist.dtype).max
    d = dist.detach()
    pos_d = torch.where(pos_mask, d, torch.full_like(d, -1.0))
    neg_d = torch.where(neg_mask, d, torch.full_like(d, big))
    p = pos_d.argmax(dim=1)
    n = neg_d.argmin(dim=1)
    valid = pos_mask.any(dim=1) & neg_mask.any(dim=1)
    rows = torch.arange(len(dist), device=dist.device)
    return MinedTriplets(p, n, dist[rows, p], dist[rows, n], valid)
