"""Channel projection of Cartesian BEVs for pose estimation: PCA over BEV cells.

Pose estimation correlates BEVs channel by channel, so its cost and a map's per-place BEV storage grow
with the channel count C (128 by default). The leading principal components of the map's BEV cells
keep most of the signal: with ``dims`` = 8 the cost falls ~16x and a place's float16 BEV is
8 x 32 x 32 x 2 bytes = 16 KB (instead of 256 KB).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class BEVProjection:
    """``project(bev) = basis^T (bev - mean)`` per cell: (B, C, X, Y) -> (B, d, X, Y).

    Attributes:
        mean: (C,) float32 channel means of the map's BEV cells.
        basis: (C, d) float32 orthonormal columns, the leading principal directions.
        explained: share of the cells' variance the d components keep.
    """

    mean: np.ndarray
    basis: np.ndarray
    explained: float

    @property
    def dims(self) -> int:
        return int(self.basis.shape[1])

    @classmethod
    def fit(cls, bevs: torch.Tensor, dims: int, max_cells: int = 200_000, seed: int = 0) -> BEVProjection:
        """PCA of the cells of BEVs (N, C, X, Y) (at most ``max_cells`` cells, sampled with ``seed``)."""
        N, C, X, Y = bevs.shape
        if dims <= 0 or dims >= C:
            return cls(np.zeros(C, np.float32), np.eye(C, dtype=np.float32), 1.0)
        cells = bevs.float().permute(0, 2, 3, 1).reshape(-1, C)
        if len(cells) > max_cells:
            g = torch.Generator().manual_seed(seed)
            cells = cells[torch.randperm(len(cells), generator=g)[:max_cells]]
        cells = cells.double()
        mean = cells.mean(0)
        cov = (cells - mean).T @ (cells - mean) / max(len(cells) - 1, 1)
        evals, evecs = torch.linalg.eigh(cov)  # ascending
        order = torch.argsort(evals, descending=True)[:dims]
        explained = float(evals[order].sum() / evals.sum().clamp(min=1e-30))
        return cls(mean.float().numpy(), evecs[:, order].float().numpy(), explained)

    def project(self, bev: torch.Tensor) -> torch.Tensor:
        """(B, C, X, Y) -> (B, d, X, Y) float32."""
        C = bev.shape[1]
        if C != len(self.mean):
            raise ValueError(f"BEVProjection: BEVs have {C} channels, the projection expects {len(self.mean)}")
        mean = torch.as_tensor(self.mean, device=bev.device)[None, :, None, None]
        basis = torch.as_tensor(self.basis, device=bev.device)
        return torch.einsum("bcxy,cd->bdxy", bev.float() - mean, basis)
