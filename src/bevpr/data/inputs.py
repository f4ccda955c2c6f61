"""The one contract from model to data: what a place model consumes.

A :class:`~bevpr.models.place_model.PlaceModel` declares its inputs as an :class:`InputSpec`
(``model.input_spec``). :func:`build_datamodule` is the only place that turns a ``datamodule`` config
plus that spec into a :class:`~bevpr.data.datamodule.PlaceDataModule` (training, evaluation), and
:meth:`InputSpec.dataset_kwargs` gives the same inputs to a bare
:class:`~bevpr.data.place_dataset.PlaceDataset` (localization). Nothing else looks into the encoder or
the fusion module to decide what to load.

How the inputs look (sizes, cropping) stays a data-pipeline setting: ``datamodule.image_size`` and
``datamodule.panorama_size`` (the encoders work at any resolution). The batch keys are in
:mod:`bevpr.data.keys`; conventions in ``docs/design.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from omegaconf import DictConfig, OmegaConf

from bevpr.errors import ConfigError

IMAGES = "images"
PANORAMA = "panorama"
KINDS = (IMAGES, PANORAMA)

# datamodule keys that come from the model's InputSpec, never from the datamodule config
SPEC_KEYS = ("input", "load_scans")


@dataclass(frozen=True)
class InputSpec:
    """What a place model needs in its batches.

    Attributes:
        kind: "images" (per-camera images + intrinsics + extrinsics: the BEV encoders) or "panorama"
            (one equirectangular panorama: the panorama encoder).
        scans: LiDAR points (``points`` (B, P, 4), ``points_valid``) in every batch (fusion models).
        polar_grid: (R, S) rings x sectors of the model's polar BEV (BEV models; None for panorama
            models). One sector is 2 pi / S radians of yaw: the yaw head's resolution.
    """

    kind: str
    scans: bool = False
    polar_grid: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"input kind must be one of {KINDS}, got {self.kind!r}")
        object.__setattr__(self, "scans", bool(self.scans))
        if self.polar_grid is not None:
            grid = tuple(int(v) for v in self.polar_grid)
            if len(grid) != 2 or min(grid) < 1:
                raise ConfigError(
                    f"polar grid (model.num_rings, model.num_sectors) must be two positive integers, got {self.polar_grid}"
                )
            object.__setattr__(self, "polar_grid", grid)
        if self.kind == IMAGES and self.polar_grid is None:
            raise ConfigError("a BEV model (input 'images') needs a polar grid: set model.num_rings, model.num_sectors")

    @property
    def images(self) -> bool:
        """True for BEV models (camera images in, polar BEV inside)."""
        return self.kind == IMAGES

    def dataset_kwargs(self, panorama_size=None) -> dict:
        """The :class:`~bevpr.data.place_dataset.PlaceDataset` arguments this spec fixes.

        Args:
            panorama_size: (Hp, Wp) pixels, ``datamodule.panorama_size``; used by panorama models only.
        """
        if self.kind == PANORAMA and panorama_size is None:
            raise ConfigError("a panorama model needs datamodule.panorama_size: [Hp, Wp]")
        pano = None if self.kind != PANORAMA else (int(panorama_size[0]), int(panorama_size[1]))
        return {"want_images": self.images, "panorama_hw": pano, "load_scans": self.scans}

    def datamodule_kwargs(self) -> dict:
        """The :class:`~bevpr.data.datamodule.PlaceDataModule` arguments this spec fixes."""
        return {"input": self.kind, "load_scans": self.scans}


def build_datamodule(dm_cfg: Mapping, spec: InputSpec, **overrides):
    """A :class:`~bevpr.data.datamodule.PlaceDataModule` from a ``datamodule`` config and a model's inputs.

    Args:
        dm_cfg: the ``datamodule`` node (``_target_`` and the loader / augmentation settings).
        spec: the model's :class:`InputSpec` (``model.input_spec``).
        overrides: further constructor arguments (e.g. ``data``).

    A config that sets ``input`` or ``load_scans`` itself (configs written before the spec existed,
    e.g. inside older checkpoints) is accepted where it agrees with the spec (or is null) and refused
    where it does not: the model decides what it consumes.
    """
    from hydra.utils import instantiate

    cfg = OmegaConf.create(dm_cfg) if not isinstance(dm_cfg, DictConfig) else dm_cfg.copy()
    want = spec.datamodule_kwargs()
    OmegaConf.set_struct(cfg, False)
    for key in SPEC_KEYS:
        given = cfg.pop(key, None)
        if given is not None and given != want[key]:
            raise ConfigError(
                f"datamodule.{key}={given} contradicts the model, which consumes {want[key]!r}; the model's "
                f"encoder and fusion decide it: remove datamodule.{key}"
            )
    return instantiate(cfg, _recursive_=False, **want, **overrides)


__all__ = ["InputSpec", "build_datamodule", "IMAGES", "PANORAMA"]
