"""PlaceModel: images (+ LiDAR) of a place -> descriptor (and polar BEV for the yaw head).

Flow (docs/design.md): backbone over every view -> encoder -> Cartesian BEV (B, C, X, Y) ->
``cartesian_to_polar`` -> polar BEV (B, C, R, S) -> [middle fusion with a LiDAR polar BEV] ->
aggregator -> descriptor. The panorama encoder instead returns an image feature map for GeM, and late
fusion concatenates descriptors. A plain ``nn.Module``: no Lightning needed for inference.
"""

from __future__ import annotations

import torch
from torch import nn

from bevpr.data import keys
from bevpr.data.inputs import InputSpec
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.models.precision import as_fp32, autocast, autocast_dtype, fp32
from bevpr.models.yaw import YawHead


class PlaceModel(nn.Module):
    """Composes backbone, encoder, optional fusion, aggregator and optional yaw head.

    ``forward(batch)`` returns a dict with ``descriptor`` (B, D), L2-normalized; for BEV encoders
    ``polar_bev`` (B, C, R, S), the (fused) polar BEV before the aggregator's channel reduction, which the
    yaw head correlates; ``branch_descriptors`` {name: (B, D_b)} when the fusion has branches.

    ``precision`` (``32-true`` | ``bf16-mixed`` | ``16-mixed``, see :mod:`bevpr.models.precision`): the
    forward runs under that autocast, with geometry, polar resampling and the aggregators in fp32; the
    descriptor and the polar BEV are always fp32.
    """

    def __init__(
        self,
        backbone: nn.Module,
        encoder: nn.Module,
        aggregator: nn.Module,
        fusion: nn.Module | None = None,
        yaw_head: YawHead | None = None,
        num_rings: int | None = None,
        num_sectors: int | None = None,
        precision: str = "32-true",
    ):
        """``num_rings``/``num_sectors``: the polar grid (R, S) of BEV models (``model.num_rings``,
        ``model.num_sectors``: the only place the grid is set); unused by the panorama encoder."""
        super().__init__()
        autocast_dtype(precision)  # validates
        self.precision = precision
        self.backbone = backbone
        self.encoder = encoder
        self.aggregator = aggregator
        self.fusion = fusion
        self.yaw_head = yaw_head
        kind = getattr(encoder, "input", "images")  # each encoder class declares what it consumes
        grid = None if kind != "images" or num_rings is None or num_sectors is None else (num_rings, num_sectors)
        self._input_spec = InputSpec(kind=kind, scans=fusion is not None, polar_grid=grid)
        self.num_rings, self.num_sectors = grid if grid is not None else (None, None)

    @property
    def input_spec(self) -> InputSpec:
        """What this model consumes (:class:`bevpr.data.inputs.InputSpec`): the data is built from it."""
        return self._input_spec

    @property
    def is_bev(self) -> bool:
        return self._input_spec.images

    @property
    def needs_lidar(self) -> bool:
        return self._input_spec.scans

    def image_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, V, 3, H, W) -> (B, V, C, h, w): the backbone over all views at once."""
        B, V = images.shape[:2]
        feats = self.backbone(images.flatten(0, 1))
        return feats.unflatten(0, (B, V))

    def bev(self, batch: dict) -> torch.Tensor:
        """Cartesian BEV (B, C, X, Y) of a batch (BEV encoders only), fp32, computed at ``precision``."""
        with autocast(self.precision, next(self.parameters()).device):
            return as_fp32(self.encoder(self.image_features(batch[keys.IMAGES]), batch))

    def to_polar(self, bev: torch.Tensor) -> torch.Tensor:
        """Cartesian (B, C, X, Y) -> polar BEV (B, C, R, S), resampled in fp32 (exact polar coordinates)."""
        with fp32(bev.device):
            return cartesian_to_polar(as_fp32(bev), self.num_rings, self.num_sectors)

    def polar(self, batch: dict) -> torch.Tensor:
        """Visual polar BEV (B, C, R, S) before fusion."""
        return self.to_polar(self.bev(batch))

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        return self.outputs(batch)

    def outputs(
        self, batch: dict, keep_bev: bool = False, bev_encoder: torch.nn.Module | None = None
    ) -> dict[str, torch.Tensor]:
        """:meth:`forward`'s dict; with ``keep_bev`` (BEV models) also ``bev``, the visual Cartesian BEV
        (B, C, X, Y) the polar BEV was resampled from (metric pose, export). ``bev_encoder`` (with
        ``keep_bev``): ``bev`` comes from this encoder instead, on the same image features (one backbone
        pass), e.g. the encoder at a finer grid for metric pose; the descriptor is unchanged."""
        with autocast(self.precision, next(self.parameters()).device):
            out = self._forward(batch, keep_bev, bev_encoder)
        out["descriptor"] = as_fp32(out["descriptor"])  # what FAISS and the losses get
        if "branch_descriptors" in out:
            out["branch_descriptors"] = {k: as_fp32(v) for k, v in out["branch_descriptors"].items()}
        return out

    def _forward(self, batch: dict, keep_bev: bool = False, bev_encoder=None) -> dict[str, torch.Tensor]:
        out: dict = {}
        if not self.is_bev:
            fmap = self.encoder(self.backbone(batch[keys.PANORAMA]), batch)
            desc = self.aggregator(fmap)
            if self.fusion is not None:  # late fusion: descriptor concatenation
                desc, branches = self.fusion(desc, batch)
                out["branch_descriptors"] = branches
            out["descriptor"] = desc
            return out
        feats = self.image_features(batch[keys.IMAGES])
        bev = as_fp32(self.encoder(feats, batch))
        if keep_bev:
            out["bev"] = bev if bev_encoder is None else as_fp32(bev_encoder(feats, batch))
        polar = self.to_polar(bev)
        if self.fusion is not None:
            polar = self.fusion(polar, batch)
            branch_fn = getattr(self.fusion, "branch_descriptors", None)
            if branch_fn is not None:
                out["branch_descriptors"] = branch_fn(polar, self.aggregator)
        out["polar_bev"] = polar
        out["descriptor"] = self.aggregator(polar)
        return out
