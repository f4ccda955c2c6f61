"""Learning-rate schedules expressed in fractions of the run (plain values, for ``_target_`` configs)."""

from __future__ import annotations

from collections.abc import Sequence

from torch.optim import Optimizer
from torch.optim.lr_scheduler import MultiStepLR


class MultiStepFraction(MultiStepLR):
    """MultiStepLR with milestones at fractions of ``max_epochs`` (the paper: x0.1 after 20 of 30 epochs)."""

    def __init__(
        self, optimizer: Optimizer, max_epochs: int, fractions: Sequence[float] = (0.667,), gamma: float = 0.1
    ):
        milestones = sorted({max(1, int(round(f * max_epochs))) for f in fractions})
        super().__init__(optimizer, milestones=milestones, gamma=gamma)
