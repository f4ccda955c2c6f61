"""Batch-hard mining and the triplet loss on hand-built cases."""

import torch

from bevpr.training.losses import triplet_margin_loss
from bevpr.training.mining import batch_hard, pair_masks


def test_pair_masks_radii():
    pos = torch.tensor([[0.0, 0.0], [1.5, 0.0], [2.5, 0.0], [10.0, 0.0]])
    p, n = pair_masks(pos, 2.0, 3.0)
    assert p.tolist() == [
        [False, True, False, False],
        [True, False, True, False],
        [False, True, False, False],
        [False, False, False, False],
    ]
    assert not p[0, 2] and not n[0, 2]  # 2.5 m: neither positive nor negative
    assert n[0, 3] and n[3, 0] and not n[0, 1]


def test_batch_hard_known_answer():
    d = torch.tensor(
        [
            [0.0, 0.3, 0.9, 0.2, 0.5],
            [0.3, 0.0, 0.4, 0.8, 0.1],
            [0.9, 0.4, 0.0, 0.6, 0.7],
            [0.2, 0.8, 0.6, 0.0, 0.3],
            [0.5, 0.1, 0.7, 0.3, 0.0],
        ],
        requires_grad=True,
    )
    pos = torch.zeros(5, 5, dtype=torch.bool)
    for a, b in [(0, 1), (0, 2), (3, 4)]:
        pos[a, b] = pos[b, a] = True
    neg = ~pos & ~torch.eye(5, dtype=torch.bool)
    neg[0, 4] = neg[4, 0] = False  # a "neither" pair
    m = batch_hard(d, pos, neg)
    # anchor 0: positives 1 (0.3), 2 (0.9) -> hardest 2; negatives {3: 0.2} -> 3
    assert m.positive[0] == 2 and m.negative[0] == 3
    # anchor 1: positive 0; negatives 2 (0.4), 3 (0.8), 4 (0.1) -> 4
    assert m.positive[1] == 0 and m.negative[1] == 4
    # anchor 4: positive 3; negatives 1 (0.1), 2 (0.7); 0 is "neither" -> 1
    assert m.positive[4] == 3 and m.negative[4] == 1
    assert m.valid.all()
    loss, active = triplet_margin_loss(m, 0.2)
    per = torch.relu(m.pos_dist - m.neg_dist + 0.2)
    assert torch.isclose(per[3], torch.tensor(0.3))  # anchor 3: pos 4 (0.3), neg 0 (0.2)
    assert torch.isclose(loss, per[per > 0].mean())
    assert float(active) == float((per > 0).float().mean())
    loss.backward()
    assert d.grad is not None and d.grad.abs().sum() > 0


def test_zero_loss_triplets_are_excluded_from_the_mean():
    d = torch.tensor([[0.0, 0.1, 2.0, 0.15], [0.1, 0.0, 2.0, 2.0], [2.0, 2.0, 0.0, 2.0], [0.15, 2.0, 2.0, 0.0]])
    pos = torch.tensor([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    neg = ~pos & ~torch.eye(4, dtype=torch.bool)
    m = batch_hard(d, pos, neg)
    assert m.valid.tolist() == [True, True, False, False]
    loss, active = triplet_margin_loss(m, 0.2)
    # anchor 0: 0.1 - 0.15 + 0.2 = 0.15 (active); anchor 1: 0.1 - 2.0 + 0.2 < 0 (inactive, not averaged)
    assert torch.isclose(loss, torch.tensor(0.15)) and float(active) == 0.5


def test_no_valid_triplet_gives_zero_loss_with_graph():
    d = torch.rand(3, 3, requires_grad=True)
    none = torch.zeros(3, 3, dtype=torch.bool)
    loss, active = triplet_margin_loss(batch_hard(d, none, ~none), 0.2)
    assert float(loss) == 0.0 and float(active) == 0.0
    loss.backward()
