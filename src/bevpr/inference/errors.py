"""Errors of the inference package; every message names the file or key and what was expected."""

from __future__ import annotations


class LocalizeError(ValueError):
    """Base class of the inference errors (bad checkpoint, bad map, bad query input)."""


class CheckpointError(LocalizeError):
    """The checkpoint is missing, corrupt, or is not a bevpr training checkpoint."""


class MapMismatchError(LocalizeError):
    """A saved map was built with a different model (or input settings) than the localizer's."""
