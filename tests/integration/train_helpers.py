"""Helpers for the training integration tests (training engineer)."""

from __future__ import annotations

import sys
from pathlib import Path

from lightning.pytorch.callbacks import Callback

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))

from place_data_helpers import write_place_dataset  # noqa: E402,F401


class StopAfterEpoch(Callback):
    """Simulates an interruption: stop after ``epoch`` (the epoch-end checkpoint is still written)."""

    def __init__(self, epoch: int = 0):
        self.epoch = epoch

    def on_validation_end(self, trainer, pl_module):
        if trainer.current_epoch >= self.epoch:
            trainer.should_stop = True
