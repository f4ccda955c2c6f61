"""``lidar=cylinder_sparse``: the paper's LiDAR branch, sparse 3D convolutions over cylindrical voxels.

points (B, P, 4) -> cylindrical voxels (height, ring, sector) on the visual polar grid, each voxel the
mean of its points' cylindrical features (MeanVFE) -> spconv sub-manifold 3D convolutions (and one
stride-2 convolution along height) -> dense -> height compression (heights stacked as channels, 1x1
conv) -> polar conv block -> polar BEV (B, out_channels, R, S).

The 0/2 pi seam is continuous: the voxels within ``seam_pad`` sectors of it are duplicated on the other
side of an extended sector axis (S + 2 * seam_pad), the 3D convolutions run on that, and the output is
cropped back to S sectors. With ``seam_pad`` >= the receptive radius of the 3D stack along sectors, this
is exactly circular padding, so rotating the cloud by whole sectors rolls the output.

Requires spconv 2.x. ``pip install 'bevpr[sparse]'`` (and ``.[dev]``) installs the CPU-only build
(package ``spconv``): forward/inference only. To train, install the CUDA build matching your torch
instead (``pip uninstall spconv && pip install spconv-cu120``; the two packages share the module name).
spconv's backward has no CPU kernel, so training this encoder on CPU is refused with a clear error at
the first training forward; use ``lidar=polar_pillars`` on CPU. CUDA tensors with the CPU-only build
are refused with the fix in the message.
"""

from __future__ import annotations

import contextlib
import importlib

import torch
from torch import nn

from bevpr.models.lidar.cylindrical import POINT_FEATURES, cylindrical_point_features, make_grid
from bevpr.models.lidar.polar_pillars import polar_block
from bevpr.models.precision import as_fp32, fp32

SPCONV_MISSING = (
    "lidar=cylinder_sparse needs spconv 2.x, which is not installed. Install it with "
    "`pip install 'bevpr[sparse]'` (CPU build, forward/inference only) or, to train on a GPU, the CUDA build "
    "matching your torch (e.g. `pip install spconv-cu120`); or use lidar=polar_pillars (pure PyTorch)."
)
CPU_ONLY_SPCONV = (
    "lidar=cylinder_sparse got CUDA tensors but the installed spconv is the CPU-only build (package `spconv`). "
    "Replace it with the CUDA build matching your torch: `pip uninstall spconv && pip install spconv-cu120` "
    "(or spconv-cu118, ...)."
)
CPU_TRAINING_REFUSED = (
    "lidar=cylinder_sparse cannot be trained on CPU: spconv's backward pass has no CPU kernel (it needs CUDA). "
    "Train on a GPU (trainer=gpu, with a CUDA build of spconv), or use lidar=polar_pillars on CPU. "
    "Inference (model.eval() or torch.no_grad()) runs on CPU."
)


def spconv_available() -> bool:
    """True when ``spconv.pytorch`` imports."""
    try:
        importlib.import_module("spconv.pytorch")
    except Exception:  # ImportError, or a broken CUDA build raising at import
        return False
    return True


def spconv_cpu_only() -> bool:
    """True when the installed spconv is the CPU-only build (it cannot run on CUDA tensors)."""
    try:
        return bool(importlib.import_module("spconv.cppconstants").CPU_ONLY_BUILD)
    except Exception:  # noqa: BLE001 - unknown layout: let spconv itself decide
        return False


def _import_spconv():
    try:
        return importlib.import_module("spconv.pytorch")
    except Exception as e:  # noqa: BLE001
        raise ImportError(f"{SPCONV_MISSING} (import error: {e})") from e


@contextlib.contextmanager
def _single_thread_on_cpu(device: torch.device):
    """spconv 2.3.8's CPU kernel for regular (strided) sparse convolutions races when torch runs with
    several intra-op threads: results differ from run to run and from a dense conv3d (measured; correct
    with one thread). The sparse stack therefore runs single-threaded on CPU (inference only)."""
    if device.type != "cpu":
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _to_dense(features: torch.Tensor, indices: torch.Tensor, spatial_shape, batch_size: int) -> torch.Tensor:
    """(N, C) features at (N, 4) [b, d0, d1, d2] indices -> dense (B, C, d0, d1, d2) (spconv's own
    ``dense()`` indexes with a list, which newer torch versions deprecate)."""
    out = features.new_zeros(batch_size, *[int(v) for v in spatial_shape], features.shape[1])
    idx = indices.long()
    out[idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3]] = features
    return out.permute(0, 4, 1, 2, 3).contiguous()


class CylinderSparseEncoder(nn.Module):
    """LiDAR points -> polar BEV (B, out_channels, R, S) with sparse 3D convolutions (spconv).

    Args:
        num_rings, num_sectors, bev_range, z_range: the visual polar grid and heights (see PolarPillarsEncoder).
        num_heights: height bins of the cylinder (halved once by a stride-2 sparse conv).
        channels: widths of the sparse 3D stack (the paper's UNet stages are 16-32-64-64).
        out_channels: channels of the output polar BEV (128 in the paper's fusion).
        intensity_scale: multiplies the intensity channel.
        allow_cpu_training: skip the CPU-training guard (only for tests of that guard's bypass).

    forward(points (B, P, 4), points_valid (B, P) | None) -> (B, out_channels, R, S).
    """

    input = "points"

    def __init__(
        self,
        num_rings: int = 40,
        num_sectors: int = 120,
        bev_range: float = 32.0,
        z_range=(0.0, 8.0),
        num_heights: int = 8,
        channels=(16, 32, 64, 64),
        out_channels: int = 128,
        intensity_scale: float = 1.0,
        allow_cpu_training: bool = False,
    ):
        super().__init__()
        spconv = _import_spconv()
        self._spconv = spconv
        self._cpu_only = spconv_cpu_only()
        if num_heights < 2 or num_heights % 2:
            raise ValueError(f"CylinderSparseEncoder: num_heights must be even and >= 2, got {num_heights}")
        channels = [int(c) for c in channels]
        if len(channels) < 3:
            raise ValueError(f"CylinderSparseEncoder: channels needs at least 3 widths, got {channels}")
        self.grid = make_grid(num_rings, num_sectors, num_heights, bev_range, z_range)
        self.num_rings, self.num_sectors, self.num_heights = self.grid.num_rings, self.grid.num_sectors, num_heights
        self.out_channels = int(out_channels)
        self.intensity_scale = float(intensity_scale)
        self.allow_cpu_training = bool(allow_cpu_training)

        c_in = len(POINT_FEATURES)
        c0, c1, c2, *rest = channels
        layers: list[nn.Module] = []

        def bn_relu(c):
            return [nn.BatchNorm1d(c, eps=1e-3, momentum=0.01), nn.ReLU()]  # not in place: spconv reuses buffers

        layers += [spconv.SubMConv3d(c_in, c0, 3, padding=1, bias=False, indice_key="subm0"), *bn_relu(c0)]
        layers += [spconv.SubMConv3d(c0, c1, 3, padding=1, bias=False, indice_key="subm0"), *bn_relu(c1)]
        # halve the height axis only: rings and sectors keep the visual grid's resolution
        layers += [
            spconv.SparseConv3d(c1, c2, 3, stride=(2, 1, 1), padding=1, bias=False, indice_key="down"),
            *bn_relu(c2),
        ]
        c = c2
        for cn in rest:
            layers += [spconv.SubMConv3d(c, cn, 3, padding=1, bias=False, indice_key="subm1"), *bn_relu(cn)]
            c = cn
        self.sparse = spconv.SparseSequential(*layers)
        self.sparse_channels = c
        # each 3x3x3 layer widens the receptive field by one sector
        self.seam_pad = 2 + 1 + len(rest)
        if self.seam_pad >= num_sectors:
            raise ValueError(
                f"CylinderSparseEncoder: {num_sectors} sectors are too few for a seam pad of {self.seam_pad}"
            )
        self.out_heights = num_heights // 2
        self.compress = polar_block(c * self.out_heights, self.out_channels, kernel_size=1)
        self.block = polar_block(self.out_channels, self.out_channels)

    def voxelize(self, points: torch.Tensor, points_valid: torch.Tensor | None = None):
        """Mean point features per occupied voxel. Returns (features (N, F), indices (N, 4) int32 as
        [batch, height, ring, sector + seam_pad] including the seam duplicates, spatial shape [H, R, S + 2p])."""
        grid = self.grid
        B = points.shape[0]
        H, R, S = grid.num_heights, grid.num_rings, grid.num_sectors
        feats, cell, mask = cylindrical_point_features(points, points_valid, grid, self.intensity_scale)
        flat = (cell + torch.arange(B, device=cell.device).unsqueeze(1) * grid.num_cells)[mask]
        f = feats[mask]
        uniq, inverse = torch.unique(flat, return_inverse=True)
        n = uniq.numel()
        total = f.new_zeros(n, f.shape[1]).index_add(0, inverse, f)
        count = f.new_zeros(n).index_add(0, inverse, torch.ones_like(inverse, dtype=f.dtype))
        vfeat = total / count.clamp(min=1).unsqueeze(1)
        b = uniq // grid.num_cells
        rem = uniq % grid.num_cells
        h = rem // (R * S)
        r = (rem // S) % R
        s = rem % S
        p = self.seam_pad
        idx = torch.stack([b, h, r, s + p], dim=1)
        # seam duplicates: sectors [0, p) also at S + p + s, sectors [S - p, S) also at s - (S - p)
        lo = s < p
        hi = s >= S - p
        idx_lo = torch.stack([b[lo], h[lo], r[lo], s[lo] + S + p], dim=1)
        idx_hi = torch.stack([b[hi], h[hi], r[hi], s[hi] - (S - p)], dim=1)
        indices = torch.cat([idx, idx_lo, idx_hi], 0).to(torch.int32)
        features = torch.cat([vfeat, vfeat[lo], vfeat[hi]], 0)
        return features, indices, [H, R, S + 2 * p]

    def forward(self, points: torch.Tensor, points_valid: torch.Tensor | None = None) -> torch.Tensor:
        if self.training and torch.is_grad_enabled() and points.device.type == "cpu" and not self.allow_cpu_training:
            raise RuntimeError(CPU_TRAINING_REFUSED)
        if points.is_cuda and self._cpu_only:
            raise RuntimeError(CPU_ONLY_SPCONV)
        B = points.shape[0]
        R, S, p = self.num_rings, self.num_sectors, self.seam_pad
        features, indices, shape = self.voxelize(points, points_valid)
        if features.shape[0] == 0:  # every scan of the batch empty: an empty LiDAR BEV
            dense = features.new_zeros(B, self.sparse_channels, self.out_heights, R, S)
        else:
            x = self._spconv.SparseConvTensor(as_fp32(features), indices, shape, B)
            with _single_thread_on_cpu(features.device), fp32(features.device):  # spconv has no bf16 kernels
                y = self.sparse(x)
            dense = _to_dense(y.features, y.indices, y.spatial_shape, B)  # (B, C, H/2, R, S + 2p)
            dense = dense[..., p : p + S]
        C, Hh = dense.shape[1], dense.shape[2]
        bev = self.compress(dense.reshape(B, C * Hh, R, S))
        return self.block(bev)
