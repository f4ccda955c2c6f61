"""Build a :class:`PlaceModel` from a composed train/evaluate config (groups backbone, encoder,
aggregator, fusion, lidar; node ``model``)."""

from __future__ import annotations

import logging

from hydra.utils import instantiate
from omegaconf import DictConfig

from bevpr.errors import ConfigError
from bevpr.models.aggregators import DFTHead
from bevpr.models.place_model import PlaceModel
from bevpr.models.precision import resolve_precision
from bevpr.models.yaw import YawHead

log = logging.getLogger(__name__)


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
    model_cfg = cfg.get("model") or {}
    grid = None
    if is_bev:
        grid = _polar_grid(model_cfg)
        _check_polar_grid(grid, aggregator, fusion)
    yaw_head = YawHead(float(model_cfg.get("yaw_temperature", 10.0))) if is_bev else None
    return PlaceModel(
        backbone=backbone,
        encoder=encoder,
        aggregator=aggregator,
        fusion=fusion,
        yaw_head=yaw_head,
        num_rings=None if grid is None else grid[0],
        num_sectors=None if grid is None else grid[1],
        precision=precision,
    )


def _polar_grid(model_cfg) -> tuple[int, int]:
    """(R, S) from ``model.num_rings`` / ``model.num_sectors``, the one definition of the polar grid."""
    values = [model_cfg.get(k) for k in ("num_rings", "num_sectors")]
    if any(v is None for v in values) or any(int(v) < 1 for v in values):
        raise ConfigError(
            f"a BEV encoder needs the polar grid: model.num_rings and model.num_sectors positive integers, got {values}"
        )
    return int(values[0]), int(values[1])


def _check_polar_grid(grid: tuple[int, int], aggregator, fusion) -> None:
    """Refuse, at build time, a polar grid the aggregator or the LiDAR branch cannot work with."""
    R, S = grid
    crop = getattr(getattr(aggregator, "dft", None), "crop", None)
    if crop is not None and (R < crop or S < crop):
        raise ConfigError(
            f"aggregator=dft keeps a {crop}x{crop} crop of the polar BEV's spectrum, but the polar grid is "
            f"model.num_rings={R} x model.num_sectors={S}: raise both to >= {crop} or lower aggregator.crop"
        )
    lidar = getattr(fusion, "lidar", None)
    lidar_grid = (getattr(lidar, "num_rings", None), getattr(lidar, "num_sectors", None))
    if lidar is not None and None not in lidar_grid and tuple(int(v) for v in lidar_grid) != grid:
        raise ConfigError(
            f"lidar.num_rings/num_sectors = {lidar_grid} but the visual polar grid is model.num_rings/num_sectors = "
            f"{grid}: the LiDAR polar BEV is fused cell by cell, keep lidar.num_rings=${{model.num_rings}} and "
            "lidar.num_sectors=${model.num_sectors}"
        )
