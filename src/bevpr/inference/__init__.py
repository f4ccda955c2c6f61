"""Inference: checkpoint loading, maps, the :class:`Localizer` (retrieval, pose, confidence), export.

The names below are imported on first use (PEP 562), so ``bevpr.inference.index`` (numpy + FAISS) can
be used without importing torch: a process that only searches a map stays small.
"""

from importlib import import_module

_EXPORTS = {
    "CheckpointError": "errors",
    "LocalizeError": "errors",
    "MapMismatchError": "errors",
    "LoadedModel": "checkpoint",
    "load_checkpoint": "checkpoint",
    "load_place_model": "checkpoint",
    "LocalizationResult": "localizer",
    "Localizer": "localizer",
    "LocalizationMap": "map",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f"bevpr.inference.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'bevpr.inference' has no attribute '{name}'")
