"""``PlaceRecognitionModule.compute_loss`` on hand-built batches and model outputs: the positive / negative masks
from positions, batch-hard triplets against a reference loop, and the yaw term's pairs, target bins and sign
(docs/design.md: entry k of the phase correlation scores query[..., s] = reference[..., s + k], i.e. the query
rig yawed by +k sectors; the anchor is the query, its hardest positive the reference)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from bevpr.data import keys
from bevpr.training.module import PlaceRecognitionModule
from tests.fixtures.config import compose_train

S = 16  # sectors
C, R = 3, 4  # polar BEV channels and rings of the hand-built outputs
MARGIN, YAW_WEIGHT, POS_R, NEG_R = 0.3, 0.5, 2.0, 3.0


@pytest.fixture(scope="module")
def module():
    cfg = compose_train(
        "encoder=vanilla",
        "encoder.grid_size=8",
        "encoder.num_heights=2",
        "model.bev_channels=4",
        "model.num_rings=4",
        f"model.num_sectors={S}",
        f"loss.margin={MARGIN}",
        f"loss.yaw_weight={YAW_WEIGHT}",
        f"loss.positive_radius={POS_R}",
        f"loss.negative_radius={NEG_R}",
        "paths.output_dir=unused",
    )
    m = PlaceRecognitionModule(cfg)
    assert m.model.yaw_head is not None
    return m


def _batch(xy, yaw):
    n = len(xy)
    return {
        keys.POSITION: torch.tensor(xy, dtype=torch.float32),
        keys.YAW: torch.tensor(yaw, dtype=torch.float32),
        keys.INDEX: torch.arange(n),
    }


def _unit(n, d=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(n, d, generator=g), dim=1)


def _shifted(reference: torch.Tensor, k: int) -> torch.Tensor:
    """The polar BEV of the rig yawed by +k sectors: query[..., s] = reference[..., s + k]."""
    return torch.roll(reference, shifts=-k, dims=-1)


def _reference_loss(module, batch, out):
    """compute_loss written as plain loops over anchors (no masks, no vectorization)."""
    xy, yaw, desc, polar = batch[keys.POSITION], batch[keys.YAW], out["descriptor"], out["polar_bev"]
    n = len(xy)
    dist = lambda i, j: float(torch.linalg.norm(desc[i] - desc[j]))  # noqa: E731
    metres = lambda i, j: math.dist(xy[i].tolist(), xy[j].tolist())  # noqa: E731
    per, yaw_terms, pos_d, neg_d = [], [], [], []
    for a in range(n):
        positives = [j for j in range(n) if j != a and metres(a, j) <= POS_R]
        negatives = [j for j in range(n) if metres(a, j) > NEG_R]
        if positives:  # the yaw pair: the hardest positive is the reference
            p = max(positives, key=lambda j: dist(a, j))
            rel = (float(yaw[a]) - float(yaw[p]) + math.pi) % (2 * math.pi) - math.pi
            target = round(rel * S / (2 * math.pi)) % S
            logits = module.model.yaw_head(polar[a : a + 1], polar[p : p + 1])[0]
            yaw_terms.append(-torch.log_softmax(logits, 0)[target])
        if positives and negatives:
            p = max(positives, key=lambda j: dist(a, j))
            q = min(negatives, key=lambda j: dist(a, j))
            per.append(max(dist(a, p) - dist(a, q) + MARGIN, 0.0))
            pos_d.append(dist(a, p))
            neg_d.append(dist(a, q))
    active = [v for v in per if v > 0]
    trip = sum(active) / len(active) if active else 0.0
    yaw_loss = float(torch.stack(yaw_terms).mean().detach()) if yaw_terms else 0.0
    return {
        "triplet_loss": trip,
        "active_triplets": len(active) / len(per) if per else 0.0,
        "pos_dist": sum(pos_d) / len(pos_d) if pos_d else 0.0,
        "neg_dist": sum(neg_d) / len(neg_d) if neg_d else 0.0,
        "yaw_loss": yaw_loss,
        "loss": trip + YAW_WEIGHT * yaw_loss,
    }


# frame 2 is 2.6 m from frame 0 (neither positive nor negative of it) but a positive of frame 1;
# frame 5 has no positive at all (no triplet, no yaw pair)
XY = [[0.0, 0.0], [1.0, 0.0], [2.6, 0.0], [40.0, 0.0], [41.5, 0.3], [80.0, 0.0]]
YAW = [0.1, 0.5, -2.0, 3.0, -3.0, 1.0]


def test_compute_loss_equals_the_reference_loop(module):
    torch.manual_seed(0)
    batch = _batch(XY, YAW)
    out = {"descriptor": _unit(6), "polar_bev": torch.randn(6, C, R, S)}
    res = module.compute_loss(batch, out)
    ref = _reference_loss(module, batch, out)
    for k, v in ref.items():
        assert float(res[k]) == pytest.approx(v, rel=1e-5, abs=1e-6), k
    assert ref["active_triplets"] > 0 and ref["yaw_loss"] > 0  # the case is not degenerate


def test_masks_from_positions_select_the_pairs(module):
    """Only frames with a positive (within 2 m) take part in the yaw term: the gradient of the yaw loss reaches
    their polar BEVs and never frame 5's; frame 0's yaw reference is frame 1, not frame 2 at 2.6 m, even when
    frame 2 would be the hardest by descriptor distance."""
    desc = _unit(6)
    desc[2] = -desc[0]  # as far from frame 0 as possible
    polar = torch.randn(6, C, R, S, requires_grad=True)
    res = module.compute_loss(_batch(XY, YAW), {"descriptor": desc, "polar_bev": polar})
    (g,) = torch.autograd.grad(res["yaw_loss"], polar)
    norms = g.flatten(1).norm(dim=1)
    assert norms[5] == 0 and (norms[:5] > 0).all(), norms
    # with frame 2 moved out of every radius, frame 0's term is unchanged: it never used frame 2
    solo = module.compute_loss(
        _batch([XY[0], XY[1]], YAW[:2]), {"descriptor": desc[:2], "polar_bev": polar[:2].detach()}
    )
    head = module.model.yaw_head
    target = round((YAW[0] - YAW[1]) * S / (2 * math.pi)) % S
    ce0 = -torch.log_softmax(head(polar[:1].detach(), polar[1:2].detach())[0], 0)[target]
    ce1 = -torch.log_softmax(head(polar[1:2].detach(), polar[:1].detach())[0], 0)[(-target) % S]
    assert float(solo["yaw_loss"]) == pytest.approx(float((ce0 + ce1) / 2), rel=1e-5)


@pytest.mark.parametrize("k", [1, 3, -2, 7])
def test_yaw_target_sign_follows_the_documented_convention(module, k):
    """Anchor 0's polar BEV is the reference (frame 1) seen from a rig yawed by +k sectors, and the batch says
    yaw[0] - yaw[1] = +k sectors: the target bin is +k, where the head's logits peak, so the loss is small.
    The opposite sign (the same BEVs with the yaws swapped) makes it large."""
    g = torch.Generator().manual_seed(k + 10)
    ref = torch.randn(1, C, R, S, generator=g)
    polar = torch.cat([_shifted(ref, k), ref])
    step = 2 * math.pi / S
    desc = _unit(2)
    head = module.model.yaw_head
    with torch.no_grad():
        logits = head(polar[:1], polar[1:])[0]
    assert int(logits.argmax()) == k % S  # the convention the head implements
    right = module.compute_loss(
        _batch([[0, 0], [1, 0]], [0.3 + k * step, 0.3]), {"descriptor": desc, "polar_bev": polar}
    )
    wrong = module.compute_loss(
        _batch([[0, 0], [1, 0]], [0.3, 0.3 + k * step]), {"descriptor": desc, "polar_bev": polar}
    )
    expected = F.cross_entropy(
        torch.stack([logits, head(polar[1:], polar[:1])[0].detach()]), torch.tensor([k % S, -k % S])
    )
    assert float(right["yaw_loss"]) == pytest.approx(float(expected), rel=1e-5)
    assert float(right["yaw_loss"]) < 0.1 * float(wrong["yaw_loss"]), (right["yaw_loss"], wrong["yaw_loss"])


def test_yaw_term_is_off_without_a_head_weight_or_positives(module):
    out = {"descriptor": _unit(6), "polar_bev": torch.randn(6, C, R, S)}
    far = [[100.0 * i, 0.0] for i in range(6)]
    res = module.compute_loss(_batch(far, YAW), out)
    assert float(res["yaw_loss"]) == 0 and float(res["triplet_loss"]) == 0 and float(res["active_triplets"]) == 0
    no_polar = module.compute_loss(_batch(XY, YAW), {"descriptor": out["descriptor"]})  # panorama models
    assert float(no_polar["yaw_loss"]) == 0
    assert float(no_polar["loss"]) == pytest.approx(float(no_polar["triplet_loss"]))
