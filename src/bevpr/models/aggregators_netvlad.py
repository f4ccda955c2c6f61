"""NetVLAD (Arandjelovic et al., CVPR 2016): a feature map or polar BEV -> an L2-normalized descriptor.

The paper's NetVLAD baseline pools an image feature map; here the same head pools either the panorama
encoder's feature map or the polar BEV (``aggregator=netvlad`` with any encoder). Each of the N = H * W
cells' features x_n (C,), L2-normalized, is softly assigned to K clusters, a_k(n) = softmax_k(w_k . x_n + b_k),
and the descriptor stacks the assignment-weighted residual sums

    V_k = sum_n a_k(n) (x_n - c_k)        (K, C)

each L2-normalized ("intra-normalization"), then the whole (K * C) vector L2-normalized, optionally projected
to ``out_dim`` (linear, then L2-normalized again).

The clusters start as random unit vectors (``init: random``, the default) or, as in the NetVLAD paper (whose
backbone is pretrained), from k-means of the local features the head will pool (``init: kmeans``): before the
first training step :func:`init_netvlad_from_batches` runs the model on a few training batches, clusters the
normalized cells with FAISS and sets the centroids, the assignment conv and its sharpness from them. Use k-means
with a pretrained backbone. From scratch the features carry no structure yet: an untrained backbone's cells crowd
into a tiny cap of the sphere, k-means centroids sit inside it, and the panorama NetVLAD trained from them scored
below the random start in the baselines study (``experiments/results/baselines.md``).

The sum runs over every cell, so on a polar BEV the descriptor is exactly invariant to a circular shift of the sectors (a yaw of the rig by whole sectors).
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
            The k-means initialisation replaces ``alpha`` by one measured on the features (see
            :meth:`init_from_features`).
        out_dim: None (keep K * C) or the size of a final linear projection.
        seed: generator seed of the centroid initialisation (the model seed is set before building anyway).
        init: ``random`` (keep the random unit centroids) or ``kmeans`` (the training sets the centroids from
            k-means of the features before its first step: :func:`init_netvlad_from_batches`).
        init_samples: at most this many feature cells go into the k-means.
    """

    INITS = ("random", "kmeans")

    def __init__(
        self,
        in_channels: int,
        clusters: int = 16,
        alpha: float = 10.0,
        out_dim: int | None = None,
        seed: int = 0,
        init: str = "random",
        init_samples: int = 50_000,
    ):
        super().__init__()
        if in_channels < 1 or clusters < 1:
            raise ValueError(f"NetVLADHead: in_channels and clusters must be >= 1, got {in_channels}, {clusters}")
        if init not in self.INITS:
            raise ValueError(f"aggregator.init: expected one of {self.INITS}, got {init!r}")
        if int(init_samples) < clusters:
            raise ValueError(f"aggregator.init_samples: expected at least clusters={clusters}, got {init_samples}")
        self.in_channels = in_channels
        self.clusters = clusters
        self.alpha = float(alpha)
        self.init = init
        self.init_samples = int(init_samples)
        self.seed = int(seed)
        g = torch.Generator().manual_seed(int(seed))
        self.centroids = nn.Parameter(F.normalize(torch.randn(clusters, in_channels, generator=g), dim=1))
        self.assign = nn.Conv2d(in_channels, clusters, kernel_size=1, bias=True)
        self.set_centroids(self.centroids.detach())
        self.proj = nn.Linear(clusters * in_channels, int(out_dim)) if out_dim else None
        self.out_dim = int(out_dim) if out_dim else clusters * in_channels

    @torch.no_grad()
    def set_centroids(self, c: torch.Tensor) -> None:
        """Centroids (K, C) and the soft assignment that goes with them: w_k = 2 alpha c_k, b_k = -alpha |c_k|^2,
        so that a_k(n) = softmax_k(-alpha |x_n - c_k|^2) for unit x_n (soft nearest centroid)."""
        c = c.to(self.centroids)
        if c.shape != self.centroids.shape:
            raise ValueError(f"NetVLADHead.set_centroids: expected {tuple(self.centroids.shape)}, got {tuple(c.shape)}")
        self.centroids.copy_(c)
        self.assign.weight.copy_((2.0 * self.alpha * c)[:, :, None, None])
        self.assign.bias.copy_(-self.alpha * c.square().sum(1))

    def init_from_features(self, cells: torch.Tensor) -> None:
        """k-means (FAISS, 25 iterations, best of 3 seeded restarts) of ``cells`` (N, C), L2-normalized per row as in
        :meth:`forward`; the K centroids (normalized back onto the unit sphere) then set the head, with ``alpha``
        measured on the same cells: alpha = ln(100) / mean(d_2 - d_1), d_1 and d_2 a cell's squared distances to
        its nearest and second-nearest centroid, so that on average a cell's nearest centroid gets 100 times the
        assignment of the second. A fixed alpha does not fit the features: an untrained backbone's cells crowd
        into a small cap of the sphere, where alpha = 10 assigns every cell almost uniformly to every cluster and
        the residual sums of all clusters look alike. (From scratch the measured alpha is large, about 1e4 for the
        tiny backbone's panorama cells: a hard assignment; see the module doc.)"""
        import faiss
        import numpy as np

        if cells.ndim != 2 or cells.shape[1] != self.in_channels:
            raise ValueError(
                f"NetVLADHead.init_from_features: expected (N, {self.in_channels}), got {tuple(cells.shape)}"
            )
        if cells.shape[0] < self.clusters:
            raise ValueError(
                f"NetVLADHead.init_from_features: {cells.shape[0]} feature cells for {self.clusters} clusters"
            )
        x = np.ascontiguousarray(F.normalize(cells.detach().float().cpu(), dim=1).numpy())
        km = faiss.Kmeans(self.in_channels, self.clusters, niter=25, nredo=3, seed=self.seed, verbose=False)
        km.train(x)
        c = np.ascontiguousarray(km.centroids / np.linalg.norm(km.centroids, axis=1, keepdims=True), dtype=np.float32)
        if self.clusters > 1:
            index = faiss.IndexFlatL2(self.in_channels)
            index.add(c)
            d2, _ = index.search(x, 2)  # squared L2 to the two nearest centroids
            gap = float(np.mean(d2[:, 1] - d2[:, 0]))
            if gap > 0:
                self.alpha = float(np.log(100.0) / gap)
        self.set_centroids(torch.from_numpy(c))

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


@torch.no_grad()
def init_netvlad_from_batches(model: nn.Module, batches, head: NetVLADHead | None = None) -> int:
    """NetVLAD's k-means initialisation from data: run ``model`` (a PlaceModel, in eval mode for the duration,
    so no BatchNorm statistic moves) on ``batches`` (an iterable of input dicts already on the model's device),
    record the input of its NetVLAD head (the panorama feature map or the fused polar BEV, (B, C, H, W)), draw at
    most ``head.init_samples`` cells (seeded) and set the head's clusters from their k-means.

    Returns the number of cells clustered (0 when the model has no NetVLAD head or its ``init`` is ``random``).
    """
    head = head if head is not None else getattr(model, "aggregator", None)
    if not isinstance(head, NetVLADHead) or head.init != "kmeans":
        return 0
    cells: list[torch.Tensor] = []

    def grab(_module, args):
        x = as_fp32(args[0]).detach()
        cells.append(x.permute(0, 2, 3, 1).reshape(-1, x.shape[1]).cpu())

    handle = head.register_forward_pre_hook(grab)
    was_training = model.training
    model.eval()
    try:
        n = 0
        for batch in batches:
            model(batch)
            n += cells[-1].shape[0]
            if n >= head.init_samples:
                break
    finally:
        handle.remove()
        model.train(was_training)
    if not cells:
        raise ValueError("init_netvlad_from_batches: no batch to cluster (empty training loader?)")
    x = torch.cat(cells)
    if x.shape[0] > head.init_samples:
        g = torch.Generator().manual_seed(head.seed)
        x = x[torch.randperm(x.shape[0], generator=g)[: head.init_samples]]
    head.init_from_features(x)
    return int(x.shape[0])
