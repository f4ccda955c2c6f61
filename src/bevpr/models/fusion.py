"""Vision-LiDAR fusion (paper V-D and Tables I-II).

- :class:`MiddleFusion` (``fusion=lidar``, mode "middle"): the LiDAR encoder (``lidar=`` group) yields a
  polar BEV on exactly the visual polar grid; the two are concatenated cell by cell (128 + 128 channels
  by default, as in the paper) and the *same* aggregator describes the fused BEV. Used by PlaceModel as
  ``fused = fusion(polar_visual, batch)``; ``fusion.branch_descriptors(fused, aggregator)`` gives the
  per-branch descriptors for per-branch recall.
- :class:`LateFusion` (``fusion=late``, mode "late"): the MinkLoc++-style late-fusion baseline of the
  panorama pipeline (Table I "Panorama (Fusion)"): a LiDAR range image through a small CNN + GeM, and
  the panorama descriptor, each brought to 128-d and L2-normalized, concatenated (256-d, unit norm).
  Used by PlaceModel as ``descriptor, branches = fusion(panorama_descriptor, batch)``.

Both read ``batch["points"]`` (B, P, 4) body frame and ``batch["points_valid"]`` (B, P); the
DataModule loads scans only when the model declares them (``PlaceModel.input_spec.scans``: any fusion).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from bevpr.data import keys
from bevpr.models.lidar.range_image import RangeImageEncoder
from bevpr.models.precision import as_fp32


def _points(batch: dict, who: str) -> tuple[torch.Tensor, torch.Tensor | None]:
    if keys.POINTS not in batch:
        raise KeyError(
            f"{who} needs LiDAR points, but the batch has no '{keys.POINTS}': the data pipeline must load scans "
            f"(bevpr.data.inputs.build_datamodule from PlaceModel.input_spec) and the dataset must have scans"
        )
    return batch[keys.POINTS], batch.get(keys.POINTS_VALID)


class MiddleFusion(nn.Module):
    """Concatenate the visual and LiDAR polar BEVs per cell: (B, Cv, R, S) -> (B, Cv + Cl, R, S).

    Args:
        lidar_encoder: points (B, P, 4), valid (B, P) -> polar BEV (B, Cl, R, S) on the visual grid
            (``lidar=polar_pillars`` or ``lidar=cylinder_sparse``); attribute ``out_channels``.
        visual_channels: Cv (``${encoder.out_channels}``).
        lidar_channels: Cl, checked against the encoder (``${lidar.out_channels}``); None: the encoder's.
        out_channels: Cv + Cl, checked (``${add:...}`` in the config); None: computed.
        mode, needs_lidar: class constants ("middle", True), accepted as arguments for configs saved in older
            checkpoints; anything else is refused.
    """

    mode = "middle"
    needs_lidar = True
    branch_names = ("visual", "lidar")

    def __init__(
        self,
        lidar_encoder: nn.Module,
        visual_channels: int,
        lidar_channels: int | None = None,
        out_channels: int | None = None,
        mode: str = "middle",
        needs_lidar: bool = True,
    ):
        super().__init__()
        if mode != "middle" or not needs_lidar:
            raise ValueError(
                f"MiddleFusion is mode 'middle' with needs_lidar=true, got mode={mode!r}, needs_lidar={needs_lidar}"
            )
        enc_channels = int(lidar_encoder.out_channels)
        if lidar_channels is not None and int(lidar_channels) != enc_channels:
            raise ValueError(
                f"fusion.lidar_channels={lidar_channels} but the LiDAR encoder outputs {enc_channels} channels"
            )
        self.lidar = lidar_encoder
        self.visual_channels = int(visual_channels)
        self.lidar_channels = enc_channels
        total = self.visual_channels + self.lidar_channels
        if out_channels is not None and int(out_channels) != total:
            raise ValueError(
                f"fusion.out_channels={out_channels} but visual ({self.visual_channels}) + LiDAR "
                f"({self.lidar_channels}) channels = {total}"
            )
        self.out_channels = total

    def lidar_bev(self, batch: dict) -> torch.Tensor:
        """The LiDAR polar BEV (B, Cl, R, S) of a batch."""
        points, valid = _points(batch, "fusion=lidar")
        return self.lidar(points, valid)

    def forward(self, polar_visual: torch.Tensor, batch: dict) -> torch.Tensor:
        if polar_visual.shape[1] != self.visual_channels:
            raise ValueError(
                f"MiddleFusion expects a visual polar BEV with {self.visual_channels} channels, got {tuple(polar_visual.shape)}"
            )
        lidar = self.lidar_bev(batch)
        if lidar.shape[0] != polar_visual.shape[0] or lidar.shape[-2:] != polar_visual.shape[-2:]:
            raise ValueError(
                f"LiDAR polar BEV {tuple(lidar.shape)} does not match the visual polar BEV {tuple(polar_visual.shape)}: "
                "the lidar config must use num_rings=${model.num_rings}, num_sectors=${model.num_sectors}"
            )
        return torch.cat([polar_visual, lidar.to(polar_visual.dtype)], dim=1)

    def split(self, fused: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(visual (B, Cv, R, S), lidar (B, Cl, R, S)) parts of a fused polar BEV."""
        return fused[:, : self.visual_channels], fused[:, self.visual_channels :]

    @torch.no_grad()
    def branch_descriptors(self, fused: torch.Tensor, aggregator: nn.Module) -> dict[str, torch.Tensor]:
        """Per-branch descriptors {"visual", "lidar"}: (B, D), L2-normalized, no gradient (for logging).

        Each is the aggregator applied to the fused BEV with the other modality's channels zeroed. For
        ``DFTHead`` the channel reduction is linear, so reduce(cat(v, 0)) = reduce_v(v) + b: the DFT
        descriptor of that branch's share of the fused map; for ``GeMHead`` (per-channel pooling) it is the
        branch's own GeM vector (the zeroed channels pool to ~0).
        """
        v, l = self.split(fused)
        return {
            "visual": aggregator(torch.cat([v, torch.zeros_like(l)], dim=1)),
            "lidar": aggregator(torch.cat([torch.zeros_like(v), l], dim=1)),
        }


class LateFusion(nn.Module):
    """Late (descriptor-level) fusion for the panorama baseline, MinkLoc++ style.

    forward(descriptor (B, visual_dim), batch) -> (descriptor (B, 2 * branch_dim) L2-normalized,
    {"visual": (B, branch_dim), "lidar": (B, branch_dim)} each L2-normalized).

    Args:
        visual_dim: the panorama descriptor's size (``${encoder.out_channels}``: GeM keeps channels); a
            linear projection brings it to ``branch_dim`` when different.
        branch_dim: per-modality descriptor size (128 in the paper, 256 in all).
        range_image: keyword arguments of :class:`RangeImageEncoder` (rows, cols, fov_deg, max_range,
            channels, z_scale, intensity_scale); its out_dim is ``branch_dim``.
        use_lidar_origin: project around the LiDAR's position (translation of ``batch["T_body_lidar"]``)
            when the batch has it, else around the body origin.
        out_channels: what the aggregator receives (the panorama feature map's channels, unchanged).
    """

    mode = "late"
    needs_lidar = True
    branch_names = ("visual", "lidar")

    def __init__(
        self,
        visual_dim: int,
        branch_dim: int = 128,
        range_image: dict | None = None,
        use_lidar_origin: bool = True,
        out_channels: int | None = None,
        mode: str = "late",
        needs_lidar: bool = True,
    ):
        super().__init__()
        if mode != "late" or not needs_lidar:
            raise ValueError(
                f"LateFusion is mode 'late' with needs_lidar=true, got mode={mode!r}, needs_lidar={needs_lidar}"
            )
        self.visual_dim = int(visual_dim)
        self.branch_dim = int(branch_dim)
        self.out_channels = self.visual_dim if out_channels is None else int(out_channels)
        self.visual_proj = (
            nn.Identity()
            if self.visual_dim == self.branch_dim
            else nn.Linear(self.visual_dim, self.branch_dim, bias=False)
        )
        ri = dict(range_image or {})
        ri["out_dim"] = self.branch_dim
        self.lidar = RangeImageEncoder(**ri)
        self.use_lidar_origin = bool(use_lidar_origin)
        self.out_dim = 2 * self.branch_dim

    def lidar_descriptor(self, batch: dict) -> torch.Tensor:
        points, valid = _points(batch, "fusion=late")
        origin = None
        T = batch.get(keys.T_BODY_LIDAR)
        if self.use_lidar_origin and T is not None:
            origin = T[:, :3, 3].to(points.dtype)
        return self.lidar(points, valid, origin)

    def forward(self, descriptor: torch.Tensor, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if descriptor.ndim != 2 or descriptor.shape[1] != self.visual_dim:
            raise ValueError(
                f"LateFusion expects a (B, {self.visual_dim}) panorama descriptor, got {tuple(descriptor.shape)}"
            )
        visual = F.normalize(as_fp32(self.visual_proj(descriptor)), dim=1)  # fp32 descriptors at any precision
        lidar = F.normalize(as_fp32(self.lidar_descriptor(batch)), dim=1)
        fused = torch.cat([visual, lidar], dim=1) / math.sqrt(2.0)  # unit norm: both halves are unit vectors
        return fused, {"visual": visual, "lidar": lidar}
