"""Inference: checkpoint loading, maps, the :class:`Localizer` (retrieval, pose, confidence), export."""

from bevpr.inference.checkpoint import LoadedModel, load_checkpoint, load_place_model
from bevpr.inference.errors import CheckpointError, LocalizeError, MapMismatchError
from bevpr.inference.localizer import LocalizationResult, Localizer
from bevpr.inference.map import LocalizationMap

__all__ = [
    "CheckpointError",
    "LoadedModel",
    "LocalizationMap",
    "LocalizationResult",
    "LocalizeError",
    "Localizer",
    "MapMismatchError",
    "load_checkpoint",
    "load_place_model",
]
