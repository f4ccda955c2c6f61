"""Shared fixtures: the tiny worlds, built once per session.

Helpers that tests import by name live in ``tests/fixtures/``: ``config`` (``compose``/``compose_train`` over
the package's ``conf/``, ``TINY_WORLD``), ``place_world`` (the pillar world writer), ``training`` (interruptions,
TensorBoard read-back, chance level, single-process evaluation);
``pyproject.toml`` puts the repository root on ``sys.path`` for pytest (``pythonpath``), so no test edits it.
Fixtures that return a dataset root are session-scoped and read-only: a test that writes must copy.
"""

from __future__ import annotations

import pytest

from tests.fixtures.config import TINY_WORLD, compose_train
from tests.fixtures.place_world import write_place_dataset


@pytest.fixture(scope="session")
def place_world(tmp_path_factory):
    """The pillar world (``tests/fixtures/place_world.py``): sessions db and query along a 120 m road, a frame
    every 1.5 m, 64x32 images from 4 cameras, random LiDAR scans; regions train x < 60, val 66-90, test >= 96."""
    return write_place_dataset(tmp_path_factory.mktemp("place_world"), length=120.0, step=1.5, with_scans=True)


@pytest.fixture(scope="session")
def tiny_synthetic_world(tmp_path_factory):
    """The tiny synthetic world (``TINY_WORLD``), generated once into the session's temporary folder.
    Returns the ``data.root`` to pass on (the dataset itself is a hashed folder below it)."""
    from bevpr.data.synthetic import ensure_synthetic

    root = tmp_path_factory.mktemp("synthetic")
    ensure_synthetic(compose_train(f"data.root={root}", *TINY_WORLD).data, workers=1)
    return root
