"""DFT/GeM aggregators and the phase-correlation yaw head: exact properties, in fp32 and inside a
bf16-mixed autocast (the model's ``precision=bf16-mixed``: inputs arrive in bf16, these stay exact)."""

import contextlib
import math

import pytest
import torch
import torch.nn.functional as F

from bevpr.geometry.polar import cartesian_to_polar
from bevpr.models.aggregators import DFTAggregator, DFTHead, GeMAggregator, GeMHead
from bevpr.models.layers import PolarConv2d
from bevpr.models.yaw import (
    YawHead,
    estimate_yaw,
    phase_correlation,
    phase_correlation_pairs,
    sector_spectrum,
    yaw_bins,
)

# (autocast context, input dtype): fp32, and bf16 inputs inside a CPU bf16 autocast
PRECISIONS = [
    pytest.param((contextlib.nullcontext, torch.float32), id="32-true"),
    pytest.param((lambda: torch.autocast("cpu", dtype=torch.bfloat16), torch.bfloat16), id="bf16-mixed"),
]


@pytest.mark.parametrize("precision", PRECISIONS)
def test_dft_invariant_to_sector_shifts_but_discriminative(precision):
    amp, dtype = precision
    torch.manual_seed(0)
    x = torch.randn(2, 3, 40, 120).to(dtype)
    agg = DFTAggregator(crop=16)
    with amp():
        d = agg(x)
        assert d.shape == (2, 3 * 256) and d.dtype == torch.float32
        torch.testing.assert_close(d.norm(dim=1), torch.ones(2))
        for k in (1, 7, 60, 119):
            rel = (agg(torch.roll(x, k, dims=-1)) - d).norm() / d.norm()
            assert rel < 1e-5
        assert (agg(torch.randn(2, 3, 40, 120).to(dtype)) - d).norm() / d.norm() > 0.1
    # a shift along rings is not a symmetry of the scene: the magnitude is still invariant to it
    # (circular), which is why the crop keeps low radial frequencies; check the crop is centred on DC
    const = torch.ones(1, 1, 40, 120)
    mag = agg.__class__(crop=16, normalize=False)(const).view(16, 16)
    assert mag[8, 8] > 0 and mag.sum() == pytest.approx(mag[8, 8].item(), rel=1e-4)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_dft_head_circular_conv_keeps_invariance(precision):
    amp, dtype = precision
    torch.manual_seed(1)
    head = DFTHead(in_channels=8)
    x = torch.randn(2, 8, 40, 120).to(dtype)
    with amp():  # the channel reduction runs in fp32 even under autocast: invariance stays exact
        d = head(x)
        assert d.shape == (2, 256) and head.out_dim == 256 and d.dtype == torch.float32
        assert ((head(torch.roll(x, 33, dims=-1)) - d).norm() / d.norm()) < 1e-5
    with pytest.raises(ValueError, match="expects 8 channels"):
        head(torch.randn(1, 4, 40, 120))


def test_polar_conv_is_shift_equivariant_along_sectors():
    torch.manual_seed(2)
    conv = PolarConv2d(2, 3, 3)
    x = torch.randn(1, 2, 6, 12)
    torch.testing.assert_close(conv(torch.roll(x, 5, -1)), torch.roll(conv(x), 5, -1))


def test_gem():
    x = torch.rand(2, 4, 5, 6) + 0.1
    torch.testing.assert_close(GeMAggregator(p=1.0)(x), x.mean(dim=(-2, -1)))
    torch.testing.assert_close(GeMAggregator(p=3.0)(torch.full((1, 2, 3, 3), 0.5)), torch.full((1, 2), 0.5))
    g = GeMHead(4)(x)
    torch.testing.assert_close(g.norm(dim=1), torch.ones(2))


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("k", [0, 5, 30, 59, 60, 61, 119])
def test_phase_correlation_recovers_shift_with_design_sign(k, precision):
    amp, dtype = precision
    torch.manual_seed(3)
    S = 120
    ref = torch.randn(2, 4, 10, S).to(dtype)
    query = torch.roll(ref, shifts=-k, dims=-1)  # query[..., s] = ref[..., s + k]
    assert torch.equal(query[..., 0], ref[..., k % S])
    with amp():
        corr = phase_correlation(query, ref)
        yaw = estimate_yaw(query, ref)
        pairs = phase_correlation_pairs(torch.cat([query, ref]), torch.tensor([0, 1]), torch.tensor([2, 3]))
    assert corr.dtype == torch.float32
    torch.testing.assert_close(pairs, corr, atol=1e-6, rtol=0)  # the training path: one FFT per BEV
    assert corr.argmax(dim=-1).tolist() == [k, k]
    assert corr.max().item() == pytest.approx(1.0, abs=1e-5)
    expected = math.remainder(k * 2 * math.pi / S, 2 * math.pi)
    if k == 60:
        expected = math.pi  # (-pi, pi]
    torch.testing.assert_close(yaw, torch.full((2,), expected), atol=1e-5, rtol=0)
    assert yaw_bins(yaw, S).tolist() == [k, k]


@pytest.mark.parametrize("num_sectors", [12, 13])
def test_sector_spectrum_half_size_backward_equals_autograd_rfft(num_sectors):
    """The yaw head's rfft with its own backward: the same spectrum, and the same gradient as autograd's
    rfft for any complex upstream gradient, imaginary parts at the DC and Nyquist bins included (S even
    and odd); gradcheck in fp64 against finite differences."""
    g = torch.Generator().manual_seed(5)
    x = torch.randn(2, 3, 4, num_sectors, dtype=torch.float64, generator=g, requires_grad=True)
    spec = sector_spectrum(x)
    ref = torch.fft.rfft(x, dim=-1)
    torch.testing.assert_close(spec, ref)
    upstream = torch.randn(ref.shape, dtype=torch.complex128, generator=g)
    (grad,) = torch.autograd.grad(spec, x, upstream)
    (grad_ref,) = torch.autograd.grad(ref, x, upstream)
    torch.testing.assert_close(grad, grad_ref, atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(sector_spectrum, (x[:1, :1],))


def test_estimate_yaw_on_rotated_cartesian_bev():
    torch.manual_seed(4)
    bev = torch.rand(1, 2, 64, 64)
    yawed = torch.rot90(bev, k=-1, dims=(-2, -1))  # the scene as seen by a rig yawed by +90 deg
    yaw = estimate_yaw(cartesian_to_polar(yawed, 20, 120), cartesian_to_polar(bev, 20, 120))
    assert yaw.item() == pytest.approx(math.pi / 2, abs=1e-4)


def test_yaw_head_loss_prefers_true_bin_and_learns_temperature():
    torch.manual_seed(5)
    head = YawHead(init_temperature=5.0)
    ref = torch.randn(3, 2, 8, 60)
    query = torch.roll(ref, shifts=-10, dims=-1)
    true = torch.full((3,), 10 * 2 * math.pi / 60)
    loss_true = head.loss(query, ref, true)
    loss_wrong = head.loss(query, ref, true + 1.0)
    assert loss_true < loss_wrong
    loss_true.backward()
    assert head.temperature.grad is not None and head.temperature.grad < 0  # sharper is better when right


@pytest.mark.parametrize(("cin", "cout", "k"), [(40, 2, 3), (30, 1, 5)])
def test_polar_conv_tap_sums_equal_the_padded_convolution(cin, cout, k):
    """The narrowing PolarConv2d (GEMM + shifted tap sums) is the circular/zero padded convolution:
    same output and same gradients (input, weight, bias)."""
    from bevpr.models.layers import PolarConv2d

    torch.manual_seed(0)
    conv = PolarConv2d(cin, cout, k).double()
    assert conv.tap_sums
    x = torch.randn(2, cin, 7, 12, dtype=torch.float64, requires_grad=True)
    ref_in = x.detach().clone().requires_grad_(True)
    ref = F.conv2d(F.pad(ref_in, (k // 2, k // 2, 0, 0), mode="circular"), conv.weight, conv.bias, padding=(k // 2, 0))
    out = conv(x)
    torch.testing.assert_close(out, ref)
    g = torch.randn_like(out)
    grads = torch.autograd.grad(out, (x, conv.weight, conv.bias), g)
    ref_grads = torch.autograd.grad(ref, (ref_in, conv.weight, conv.bias), g)
    for a, b in zip(grads, ref_grads):
        torch.testing.assert_close(a, b)
