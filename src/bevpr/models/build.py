"""Build a :class:`PlaceModel` from a composed train/evaluate config (groups backbone, encoder,
aggregator, fusion, lidar; node ``model``)."""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig

from bevpr.models.aggregators import DFTHead
from bevpr.models.place_model import PlaceModel
from bevpr.models.precision import resolve_precision
from bevpr.models.yaw import YawHead

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A combination of config choices that has no meaning; the message names the keys."""


def _has_target(node) -> bool:
    return node is not None and node.get("_target_") not in (None, "", "null")


def build_place_model(cfg: DictConfig) -> PlaceModel:
    """Instantiate backbone, encoder, aggregator, fusion and the yaw head; refuse meaningless combinations."""
    backbone = instantiate(cfg.backbone)
    encoder = instantiate(cfg.encoder)
    aggregator = instantiate(cfg.aggregator)
    fusion_cfg = cfg.get("fusion")
    fusion = instantiate(fusion_cfg) if _has_target(fusion_cfg) else None
    is_bev = getattr(encoder, "input", "images") == "images"
    if not is_bev and isinstance(aggregator, DFTHead):
        raise ConfigError(
            "encoder=panorama yields an image feature map, but aggregator=dft needs a polar BEV: use aggregator=gem "
            "(the default for encoder=panorama) or a BEV encoder (encoder=vanilla|deformable)"
        )
    if fusion is not None:
        mode = getattr(fusion, "mode", None)
        if mode == "middle" and not is_bev:
            raise ConfigError(
                "fusion=lidar fuses polar BEVs and needs encoder=vanilla|deformable, not encoder=panorama"
            )
        if mode == "late" and is_bev:
            raise ConfigError(
                "fusion=late concatenates descriptors of the panorama baseline and needs encoder=panorama"
            )
    # a checkpoint without the key predates mixed precision: it was trained in fp32
    precision, why = resolve_precision(cfg.get("precision", "32-true"), (cfg.get("trainer") or {}).get("accelerator"))
    if cfg.get("precision") == "auto":
        log.info("precision=%s (auto: %s)", precision, why)
    model_cfg = cfg.get("model", {})
    yaw_head = YawHead(float(model_cfg.get("yaw_temperature", 10.0))) if is_bev else None
    return PlaceModel(
        backbone=backbone,
        encoder=encoder,
        aggregator=aggregator,
        fusion=fusion,
        yaw_head=yaw_head,
        num_rings=int(model_cfg.get("num_rings", 40)),
        num_sectors=int(model_cfg.get("num_sectors", 120)),
        precision=precision,
    )
