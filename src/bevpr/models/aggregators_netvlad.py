"""NetVLAD (Arandjelovic et al., CVPR 2016): a feature map or polar BEV -> an L2-normalized descriptor.

The paper's NetVLAD baseline pools an image feature map; here the same head pools either the panorama
encoder's feature map or the polar BEV (``aggregator=netvlad`` with any encoder). Each of the N = H * W
cells' features x_n (C,), L2-normalized, is softly assigned to K clusters, a_k(n) = softmax_k(w_k . x_n + b_k),
and the descriptor stacks the assignment-weighted residual sums

    V_k = sum_n a_k(n) (x_n - c_k)        (K, C)

each L2-normalized ("intra-normalization"), then the whole (K * C) vector L2-normalized, optionally projected
to ``out_dim`` (linear, then L2-normalized again). The sum runs over every cell, so on a polar BEV the
descriptor is exactly invariant to a circular shift of the sectors (a yaw of the rig by whole sectors).
Computed in fp32 with autocast off whatever the model's precision, like the other aggregators
(:mod:`bevpr.models.precision`): descriptors leave the model in fp32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from bevpr.models.precision import as_fp32, fp32


class NetVLADHead(nn.Module):
    """(B, C, H, W) -> (B, out_dim): NetVLAD with ``clusters`` clusters (out_dim = clusters * C unless projected).

    Args:
        in_channels: C, the channels of the feature map / polar BEV.
        clusters: K.
        alpha: sharpness of the initial soft assignment; the 1x1 assignment conv starts as
            w_k = 2 alpha c_k, b_k = -alpha |c_k|^2, i.e. softmax(-alpha |x - c_k|^2) (soft nearest centroid).
            The centroids start as random unit vectors (no data to cluster at construction) and are learned.
        out_dim: None (keep K * C) or the size of a final linear projection.
        seed: generator seed of the centroid initialisation (the model seed is set before building anyway).
    """

    def __init__(
        self, in_channels: int, clusters: int = 16, alpha: float = 10.0, out_dim: int | None = None, seed: int = 0
    ):
        super().__init__()
        if in_channels < 1 or clusters < 1:
            raise ValueError(f"NetVLADHead: in_channels and clusters must be >= 1, got {in_channels}, {clusters}")
        self.in_channels = in_channels
        self.clusters = clusters
        g = torch.Generator().manual_seed(int(seed))
        c = F.normalize(torch.randn(clusters, in_channels, generator=g), dim=1)
        self.centroids = nn.Parameter(c)
        self.assign = nn.Conv2d(in_channels, clusters, kernel_size=1, bias=True)
        with torch.no_grad():
            self.assign.weight.copy_((2.0 * alpha * c)[:, :, None, None])
            self.assign.bias.copy_(-alpha * c.square().sum(1))
        self.proj = nn.Linear(clusters * in_channels, int(out_dim)) if out_dim else None
        self.out_dim = int(out_dim) if out_dim else clusters * in_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"NetVLADHead expects (B, {self.in_channels}, H, W), got input of shape {tuple(x.shape)}")
        with fp32(x.device):
            x = F.normalize(as_fp32(x), dim=1)
            a = torch.softmax(self.assign(x), dim=1).flatten(2)  # (B, K, N)
            feats = x.flatten(2)  # (B, C, N)
            # sum_n a_k(n) x_n - (sum_n a_k(n)) c_k, as one batched matmul (no loop over cells or clusters)
            vlad = torch.bmm(a, feats.transpose(1, 2)) - a.sum(-1, keepdim=True) * self.centroids[None]
            vlad = F.normalize(vlad, dim=2).flatten(1)
            vlad = F.normalize(vlad, dim=1)
            if self.proj is not None:
                vlad = F.normalize(self.proj(vlad), dim=1)
            return vlad
