"""Batch sampler of positive pairs for batch-hard triplet mining.

Each batch holds ``batch_size // 2`` pairs (anchor, positive): anchors are drawn without replacement
from a seeded per-epoch permutation of the frames that have at least one positive; the positive is
drawn among the anchor's positives, from another session when there is one (and
``prefer_other_session``). Anchors too close (< ``separation`` metres) to a frame already in the
batch are deferred to a later batch where possible, so a batch shows several distinct places, each
with at least one positive.

It yields lists of ``(index, sample_seed)``: :class:`~bevpr.data.place_dataset.PlaceDataset` seeds
its augmentation with ``sample_seed``, so an epoch is reproducible from ``(seed, epoch)`` alone,
whatever the number of workers. Under DDP each rank takes every ``world_size``-th batch.

Mid-epoch resume: :meth:`load_state_dict` with ``start_batch`` = k makes the next iteration skip this rank's
first k batches of the epoch. ``len()`` stays the epoch's full batch count, because Lightning counts the
batches restored from the checkpoint itself and stops the epoch at ``len()``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence

import numpy as np
from torch.utils.data import Sampler


class PositivePairBatchSampler(Sampler[list[tuple[int, int]]]):
    """Args:
    positives: per frame, indices of its positives (from a KD-tree on positions).
    session_id: (N,) session of each frame.
    batch_size: frames per batch, even, >= 4.
    xy: (N, 2) positions, used with ``separation`` to keep places in a batch apart (optional).
    separation: metres; anchors within this of a frame already in the batch are deferred.
    seed: base seed; the epoch's order depends on (seed, epoch) only.
    rank, world_size: DDP sharding of batches.
    """

    def __init__(
        self,
        positives: Sequence[np.ndarray],
        session_id: np.ndarray,
        batch_size: int,
        xy: np.ndarray | None = None,
        separation: float = 0.0,
        seed: int = 0,
        prefer_other_session: bool = True,
        lookahead: int = 8,
        rank: int = 0,
        world_size: int = 1,
    ):
        if batch_size < 4 or batch_size % 2:
            raise ValueError(f"batch_size must be even and >= 4 (pairs of positives), got {batch_size}")
        self.positives = [np.asarray(p, dtype=np.int64) for p in positives]
        self.session_id = np.asarray(session_id)
        self.anchors = np.array([i for i, p in enumerate(self.positives) if len(p)], dtype=np.int64)
        self.pairs = batch_size // 2
        if len(self.anchors) < self.pairs:
            raise ValueError(
                f"only {len(self.anchors)} frames have a positive; a batch needs {self.pairs} (lower the batch size "
                "or check positive_radius and the training sessions)"
            )
        # the other-session positives of each anchor, once
        self.other = [p[self.session_id[p] != self.session_id[i]] for i, p in enumerate(self.positives)]
        self.batch_size = batch_size
        self.xy = None if xy is None else np.asarray(xy, dtype=np.float64)
        self.separation = float(separation)
        self.seed = int(seed)
        self.prefer_other_session = prefer_other_session
        self.lookahead = int(lookahead)
        self.rank, self.world_size = int(rank), int(world_size)
        self.epoch = 0
        self.start_batch = 0  # batches of the current epoch to skip (mid-epoch resume)

    @property
    def sampler(self) -> PositivePairBatchSampler:
        """Lightning calls ``set_epoch`` on ``loader.sampler`` and ``loader.batch_sampler.sampler`` only, never on
        the batch sampler itself; exposing the epoch-aware object here is what makes it reach :meth:`set_epoch`
        (without it every epoch repeated epoch 0's batches and augmentation seeds)."""
        return self

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning before every epoch (through :attr:`sampler`), with the epoch's index."""
        if epoch != self.epoch:
            self.start_batch = 0
        self.epoch = int(epoch)

    @property
    def num_batches_total(self) -> int:
        return len(self.anchors) // self.pairs

    def __len__(self) -> int:
        return self.num_batches_total // self.world_size

    def _far(self, i: int, members: list[int]) -> bool:
        if self.xy is None or self.separation <= 0 or not members:
            return True
        return bool(np.min(np.linalg.norm(self.xy[members] - self.xy[i], axis=1)) >= self.separation)

    def batches(self, epoch: int) -> list[list[tuple[int, int]]]:
        """All batches of an epoch (every rank's), deterministic in (seed, epoch)."""
        rng = np.random.default_rng([self.seed, epoch])
        pool = deque(rng.permutation(self.anchors).tolist())
        out = []
        for _ in range(self.num_batches_total):
            members: list[int] = []
            deferred = []
            scanned = 0
            while len(members) < 2 * self.pairs:
                if not pool:  # anchors used up as positives of others: top up at random
                    pool.extend(rng.permutation(self.anchors)[: self.pairs].tolist())
                a = pool.popleft()
                scanned += 1
                if a in members or (scanned <= self.lookahead * self.pairs and not self._far(a, members)):
                    if a not in members:
                        deferred.append(a)
                    continue
                cand = self.other[a] if (self.prefer_other_session and len(self.other[a])) else self.positives[a]
                free = [p for p in cand.tolist() if p not in members]
                p = int(rng.choice(free)) if free else int(rng.choice(cand))
                members += [int(a), p]
            pool.extendleft(reversed(deferred))
            seeds = rng.integers(0, 2**31 - 1, size=len(members))
            out.append([(m, int(s)) for m, s in zip(members, seeds)])
        return out

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        mine = self.batches(self.epoch)[self.rank :: self.world_size][: self.num_batches_total // self.world_size]
        start, self.start_batch = self.start_batch, 0
        yield from mine[start:]

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "start_batch": self.start_batch, "seed": self.seed}

    def load_state_dict(self, state: dict) -> None:
        self.epoch = int(state["epoch"])
        self.start_batch = int(state.get("start_batch", 0))
        self.seed = int(state.get("seed", self.seed))
