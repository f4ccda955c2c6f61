"""Spectrum centring in the DFT head: batch / running means, exact invariance kept, and the collapse it removes."""

import contextlib

import numpy as np
import pytest
import torch

from bevpr.inference.packing import DFTPacking
from bevpr.models.aggregators import DFTHead, SpectrumCentring
from bevpr.training.module import pairwise_l2

PRECISIONS = [
    pytest.param((contextlib.nullcontext, torch.float32), id="32-true"),
    pytest.param((lambda: torch.autocast("cpu", dtype=torch.bfloat16), torch.bfloat16), id="bf16-mixed"),
]


def test_centring_training_uses_the_batch_mean_and_tracks_a_running_mean():
    c = SpectrumCentring(3, momentum=0.5).train()
    a = torch.tensor([[1.0, 2.0, 3.0], [3.0, 6.0, 5.0]])
    torch.testing.assert_close(c(a), a - torch.tensor([2.0, 4.0, 4.0]))
    torch.testing.assert_close(c.running_mean, torch.tensor([2.0, 4.0, 4.0]))  # the first batch sets it
    b = torch.tensor([[0.0, 0.0, 0.0], [4.0, 0.0, 2.0]])
    c(b)
    torch.testing.assert_close(c.running_mean, torch.tensor([2.0, 2.0, 2.5]))  # then momentum 0.5
    c.eval()
    torch.testing.assert_close(c(a), a - torch.tensor([2.0, 2.0, 2.5]))
    assert int(c.batches_seen) == 2


def test_centring_gradient_flows_through_the_batch_mean():
    c = SpectrumCentring(2).train()
    x = torch.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]], requires_grad=True)
    c(x)[0, 0].backward()
    torch.testing.assert_close(x.grad[:, 0], torch.tensor([1 - 1 / 3, -1 / 3, -1 / 3]))


def test_centring_refuses_a_single_place_in_training_and_a_bad_momentum():
    with pytest.raises(ValueError, match=r"at least 2 places.*got 1.*model\.spectrum_centring=false"):
        SpectrumCentring(4).train()(torch.ones(1, 4))
    with pytest.raises(ValueError, match="momentum must be in"):
        SpectrumCentring(4, momentum=0.0)
    torch.testing.assert_close(SpectrumCentring(4).eval()(torch.ones(1, 4)), torch.ones(1, 4))  # nothing seen yet


@pytest.mark.parametrize("precision", PRECISIONS)
def test_centred_head_stays_exactly_invariant_and_point_symmetric(precision):
    amp, dtype = precision
    torch.manual_seed(3)
    head = DFTHead(in_channels=6, centre=True)
    with amp():
        head.train()(torch.randn(8, 6, 40, 120).to(dtype))  # sets a non-zero running mean
        head.eval()
        x = torch.randn(3, 6, 40, 120).to(dtype)
        d = head(x)
        assert d.dtype == torch.float32 and head.centring.running_mean.abs().sum() > 0
        torch.testing.assert_close(d.norm(dim=1), torch.ones(3))
        for k in (1, 17, 60):
            assert (head(torch.roll(x, k, dims=-1)) - d).norm() / d.norm() < 1e-5
    DFTPacking(40, 120, 16).check(d.detach().numpy().astype(np.float64))  # the packing's symmetry still holds


def test_centring_separates_places_that_share_a_large_common_map():
    """The collapsed state of the 3-epoch recipe: every reduced map is one common radial profile plus a small
    place-dependent part. Uncentred, the normalized spectra are nearly parallel; centred, places are far apart."""
    torch.manual_seed(4)
    common = 8.0 + torch.linspace(0.0, 1.0, 40)[:, None].expand(40, 120)
    maps = common + 0.03 * torch.randn(16, 40, 120)  # 16 places: (16, 40, 120)
    head = DFTHead(in_channels=1, centre=False)
    with torch.no_grad():  # an identity channel reduction, so the maps reach the DFT as they are
        head.reduce.weight.zero_()
        head.reduce.weight[0, 0, 1, 1] = 1.0
        head.reduce.bias.zero_()
    centred = DFTHead(in_channels=1, centre=True).train()
    centred.reduce.load_state_dict(head.reduce.state_dict())
    x = maps[:, None]
    off_diagonal = ~torch.eye(16, dtype=torch.bool)
    d_plain = pairwise_l2(head(x))[off_diagonal]
    d_centred = pairwise_l2(centred(x))[off_diagonal]
    assert d_plain.max() < 0.05
    assert d_centred.min() > 0.5
