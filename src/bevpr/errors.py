"""Errors a user causes (a config mistake, a bad path, a corrupt file, bad data).

Every other exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """Base of the errors a user can fix; the message names the file, field or config key."""


class ConfigError(UserError, ValueError):
    """A config value or a combination of config choices that has no meaning; the message names the keys."""


class PlaceDatasetError(UserError, ValueError):
    """Invalid place-dataset or raw-dataset content; the message names the file and the field
    (re-exported by :mod:`bevpr.data.format`, where it is usually imported from)."""
