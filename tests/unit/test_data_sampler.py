"""Invariants of the positive-pair batch sampler."""

import numpy as np
import pytest

from bevpr.data.place_dataset import positives_within
from bevpr.data.sampler import PositivePairBatchSampler


def _two_sessions(n=60):
    rng = np.random.default_rng(0)
    xy = np.concatenate(
        [
            np.stack([np.arange(n) * 1.0, np.zeros(n)], 1),
            np.stack([np.arange(n) * 1.0 + rng.uniform(-0.3, 0.3, n), np.full(n, 0.5)], 1),
        ]
    )
    sess = np.repeat([0, 1], n)
    return xy, sess, positives_within(xy, 2.0)


def test_batches_are_pairs_of_positives_from_other_sessions():
    xy, sess, pos = _two_sessions()
    s = PositivePairBatchSampler(pos, sess, 8, xy=xy, separation=3.0, seed=1)
    batches = list(s)
    assert len(batches) == len(s) == 120 // 4
    for b in batches:
        idx = [i for i, _ in b]
        assert len(idx) == 8 and len(set(idx)) == 8
        d = np.linalg.norm(xy[idx][:, None] - xy[idx][None], axis=-1)
        for k in range(0, 8, 2):
            a, p = idx[k], idx[k + 1]
            assert p in pos[a]
            assert sess[a] != sess[p]  # positives preferably from another session (always available here)
            # every member has >= 1 positive in the batch
        assert all(((d[i] <= 2.0) & (np.arange(8) != i)).any() for i in range(8))
        # several places per batch: the 4 anchors are >= 3 m apart
        anchors = idx[0::2]
        da = np.linalg.norm(xy[anchors][:, None] - xy[anchors][None], axis=-1)
        assert (da[~np.eye(4, dtype=bool)] >= 3.0).all()


def test_seeded_and_epoch_dependent():
    xy, sess, pos = _two_sessions()
    a = PositivePairBatchSampler(pos, sess, 8, xy=xy, separation=3.0, seed=1)
    b = PositivePairBatchSampler(pos, sess, 8, xy=xy, separation=3.0, seed=1)
    assert list(a) == list(b)
    b.set_epoch(1)
    assert list(a) != list(b)
    c = PositivePairBatchSampler(pos, sess, 8, xy=xy, separation=3.0, seed=2)
    assert list(a) != list(c)
    # sample seeds differ within a batch (augmentation differs per frame)
    assert len({s for _, s in list(a)[0]}) == 8


def test_each_epoch_covers_most_anchors():
    xy, sess, pos = _two_sessions()
    s = PositivePairBatchSampler(pos, sess, 8, xy=xy, separation=3.0, seed=0)
    seen = {i for b in s for i, _ in b}
    assert len(seen) >= 0.9 * len(xy)


def test_ddp_shards_are_disjoint_and_equal_length():
    xy, sess, pos = _two_sessions()
    r0 = PositivePairBatchSampler(pos, sess, 8, xy=xy, seed=3, rank=0, world_size=2)
    r1 = PositivePairBatchSampler(pos, sess, 8, xy=xy, seed=3, rank=1, world_size=2)
    b0, b1 = list(r0), list(r1)
    assert len(b0) == len(b1) == len(r0) == 15
    assert not {tuple(x) for b in b0 for x in b} & {tuple(x) for b in b1 for x in b}


def test_mid_epoch_state_skips_consumed_batches():
    xy, sess, pos = _two_sessions()
    s = PositivePairBatchSampler(pos, sess, 8, xy=xy, seed=3)
    full = list(s)
    s.load_state_dict({"epoch": 0, "start_batch": 5})
    assert len(s) == len(full)  # the epoch's length: Lightning counts the 5 restored batches itself
    assert list(s) == full[5:]
    assert list(s) == full  # the skip applies once
    s.load_state_dict({"epoch": 0, "start_batch": 5})
    s.set_epoch(1)  # a checkpoint from the end of epoch 0: nothing to skip in epoch 1
    assert list(s) == s.batches(1)


def test_invalid_arguments():
    xy, sess, pos = _two_sessions()
    with pytest.raises(ValueError, match="even"):
        PositivePairBatchSampler(pos, sess, 7)
    with pytest.raises(ValueError, match="have a positive"):
        PositivePairBatchSampler([np.zeros(0, int)] * 10, np.zeros(10, int), 4)


def test_lightning_reaches_set_epoch_through_the_loader():
    """Lightning sets the epoch on ``loader.sampler`` / ``loader.batch_sampler.sampler`` only."""
    from lightning.fabric.utilities.data import _set_sampler_epoch
    from torch.utils.data import DataLoader

    xy, sess, pos = _two_sessions()
    s = PositivePairBatchSampler(pos, sess, 8, xy=xy, seed=3)
    loader = DataLoader(range(len(xy)), batch_sampler=s, collate_fn=list)
    _set_sampler_epoch(loader, 1)
    assert s.epoch == 1 and list(s) == s.batches(1) != s.batches(0)
