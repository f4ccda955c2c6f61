"""multi_scale_deformable_attention equals a slow reference loop (forward and gradient)."""

from __future__ import annotations

import math

import pytest
import torch

from bevpr.models.ops.deformable_attention import (
    multi_scale_deformable_attention,
    multi_scale_deformable_attention_embedding_bag,
    multi_scale_deformable_attention_grid_sample,
    multi_scale_deformable_attention_matmul,
)

IMPLEMENTATIONS = [
    multi_scale_deformable_attention,
    multi_scale_deformable_attention_embedding_bag,
    multi_scale_deformable_attention_grid_sample,
    multi_scale_deformable_attention_matmul,
]
IDS = ["dispatch", "embedding_bag", "grid_sample", "matmul"]

SHAPES = [(6, 4), (3, 2)]  # mmcv's test fixture sizes


def _bilinear_reference(v: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Sample v (C, H, W) at a normalized location (x, y) in [0, 1]: px = x W - 0.5, zeros outside."""
    C, H, W = v.shape
    px = x * W - 0.5
    py = y * H - 0.5
    x0 = math.floor(px.item())
    y0 = math.floor(py.item())
    out = v.new_zeros(C)
    for yi in (y0, y0 + 1):
        for xi in (x0, x0 + 1):
            if 0 <= xi < W and 0 <= yi < H:
                wx = 1.0 - (px - xi).abs()
                wy = 1.0 - (py - yi).abs()
                out = out + wx * wy * v[:, yi, xi]
    return out


def _reference(value, shapes, loc, weights):
    bs, _, heads, ch = value.shape
    nq, points = loc.shape[1], loc.shape[4]
    starts = [0]
    for h, w in shapes:
        starts.append(starts[-1] + h * w)
    rows = []
    for b in range(bs):
        for q in range(nq):
            per_head = []
            for m in range(heads):
                acc = value.new_zeros(ch)
                for lv, (h, w) in enumerate(shapes):
                    vmap = value[b, starts[lv] : starts[lv + 1], m].reshape(h, w, ch).permute(2, 0, 1)
                    for p in range(points):
                        s = _bilinear_reference(vmap, loc[b, q, m, lv, p, 0], loc[b, q, m, lv, p, 1])
                        acc = acc + weights[b, q, m, lv, p] * s
                per_head.append(acc)
            rows.append(torch.cat(per_head))
    return torch.stack(rows).view(bs, nq, heads * ch)


def _inputs(seed: int = 0, bs=2, nq=3, heads=2, ch=3, points=2, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    keys = sum(h * w for h, w in SHAPES)
    value = torch.randn(bs, keys, heads, ch, generator=g, dtype=dtype)
    # some locations outside [0, 1] to exercise zero padding at the borders
    loc = torch.rand(bs, nq, heads, len(SHAPES), points, 2, generator=g, dtype=dtype) * 1.4 - 0.2
    weights = torch.rand(bs, nq, heads, len(SHAPES), points, generator=g, dtype=dtype)
    weights = weights / weights.sum((-1, -2), keepdim=True)
    return value, loc, weights


@pytest.mark.parametrize("msda", IMPLEMENTATIONS, ids=IDS)
def test_forward_equals_reference_loop(msda):
    value, loc, weights = _inputs()
    shapes = torch.tensor(SHAPES, dtype=torch.long)
    fast = msda(value, shapes, loc, weights)
    slow = _reference(value, SHAPES, loc, weights)
    assert fast.shape == (2, 3, 2 * 3)
    torch.testing.assert_close(fast, slow, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("msda", IMPLEMENTATIONS, ids=IDS)
def test_known_sample_pixel_centre_and_corner(msda):
    # a single 2x2 map: location of pixel (1, 0)'s centre is x = 1.5 / 2, y = 0.5 / 2
    value = torch.arange(4.0, dtype=torch.float64).view(1, 4, 1, 1)
    loc = torch.tensor([0.75, 0.25], dtype=torch.float64).view(1, 1, 1, 1, 1, 2)
    w = torch.ones(1, 1, 1, 1, 1, dtype=torch.float64)
    out = msda(value, [(2, 2)], loc, w)
    assert out.item() == pytest.approx(1.0)
    # the top-left corner (0, 0) lies a quarter into the top-left pixel's support: 1/4 of its value
    loc0 = torch.zeros(1, 1, 1, 1, 1, 2, dtype=torch.float64)
    value1 = torch.ones(1, 4, 1, 1, dtype=torch.float64)
    assert msda(value1, [(2, 2)], loc0, w).item() == pytest.approx(0.25)


@pytest.mark.parametrize("msda", IMPLEMENTATIONS, ids=IDS)
def test_gradients_equal_reference_loop(msda):
    value, loc, weights = _inputs(seed=1, bs=1, nq=2)
    tensors_fast = [t.clone().requires_grad_(True) for t in (value, loc, weights)]
    tensors_slow = [t.clone().requires_grad_(True) for t in (value, loc, weights)]
    g = torch.Generator().manual_seed(2)
    upstream = torch.randn(1, 2, 6, generator=g, dtype=torch.float64)
    (msda(tensors_fast[0], SHAPES, *tensors_fast[1:]) * upstream).sum().backward()
    (_reference(tensors_slow[0], SHAPES, *tensors_slow[1:]) * upstream).sum().backward()
    for a, b in zip(tensors_fast, tensors_slow):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("msda", IMPLEMENTATIONS, ids=IDS)
def test_gradcheck(msda):
    value, loc, weights = _inputs(seed=3, bs=1, nq=2, heads=2, ch=2, points=1)
    loc = loc.clamp(0.05, 0.95)
    args = [t.clone().requires_grad_(True) for t in (value, loc, weights)]
    assert torch.autograd.gradcheck(lambda v, l, w: msda(v, SHAPES, l, w), args, eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("msda", IMPLEMENTATIONS, ids=IDS)
def test_shape_mismatch_is_refused(msda):
    value, loc, weights = _inputs()
    with pytest.raises(ValueError, match="keys"):
        msda(value[:, :-1], SHAPES, loc, weights)


def test_implementations_agree_at_scale():
    g = torch.Generator().manual_seed(5)
    shapes = [(7, 12), (4, 6)]
    value = torch.randn(3, 7 * 12 + 4 * 6, 4, 8, generator=g)
    loc = torch.rand(3, 50, 4, 2, 5, 2, generator=g) * 1.2 - 0.1
    w = torch.rand(3, 50, 4, 2, 5, generator=g)
    ref = multi_scale_deformable_attention_grid_sample(value, shapes, loc, w)
    for impl in (multi_scale_deformable_attention_embedding_bag, multi_scale_deformable_attention_matmul):
        torch.testing.assert_close(impl(value, shapes, loc, w), ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(("ch", "expected"), [(8, "matmul"), (2, "grid_sample")], ids=["small-map", "large-map"])
def test_training_dispatch_uses_the_matmul_only_where_its_matrix_is_small(monkeypatch, ch, expected):
    """keys = 108; levels x points x C_h = 2 x 5 x ch: matmul iff 108 <= 2 x that (ch 8: 160; ch 2: 40)."""
    import bevpr.models.ops.deformable_attention as msda_module

    called = []
    for name in ("matmul", "grid_sample"):
        impl = getattr(msda_module, f"multi_scale_deformable_attention_{name}")
        monkeypatch.setattr(
            msda_module, f"multi_scale_deformable_attention_{name}",
            lambda *a, _impl=impl, _n=name: called.append(_n) or _impl(*a),
        )  # fmt: skip
    g = torch.Generator().manual_seed(8)
    value = torch.randn(1, 7 * 12 + 4 * 6, 2, ch, generator=g, requires_grad=True)
    loc = torch.rand(1, 6, 2, 2, 5, 2, generator=g)
    w = torch.rand(1, 6, 2, 2, 5, generator=g)
    msda_module.multi_scale_deformable_attention(value, [(7, 12), (4, 6)], loc, w)
    assert called == [expected]


def test_far_outside_locations_read_zero_with_zero_gradient():
    g = torch.Generator().manual_seed(6)
    value = torch.randn(1, 6 * 4 + 3 * 2, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    far = torch.tensor([-5.0, -0.6, 1.6, 9.0], dtype=torch.float64)
    loc = torch.stack(torch.meshgrid(far, far, indexing="ij"), -1).view(1, 16, 1, 1, 1, 2)
    loc = loc.expand(1, 16, 2, 2, 1, 2).clone().requires_grad_(True)
    w = torch.ones(1, 16, 2, 2, 1, dtype=torch.float64)
    for msda in IMPLEMENTATIONS:
        out = msda(value, SHAPES, loc, w)
        assert torch.all(out == 0)
        out.sum().backward()
        assert torch.all(loc.grad == 0) and torch.all(value.grad == 0)


def test_chunked_embedding_bag_equals_one_call(monkeypatch):
    import bevpr.models.ops.deformable_attention as msda_module

    value, loc, weights = _inputs(seed=7, bs=2, nq=9, dtype=torch.float32)
    whole = multi_scale_deformable_attention_embedding_bag(value, SHAPES, loc, weights)
    monkeypatch.setattr(msda_module, "_CHUNK_POINTS", 20)  # chunks of 2 queries
    chunked = multi_scale_deformable_attention_embedding_bag(value, SHAPES, loc, weights)
    torch.testing.assert_close(chunked, whole, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("grad", [False, True], ids=["inference", "training"])
def test_dispatch_inside_bf16_autocast_equals_reference_loop(grad):
    """precision=bf16-mixed: the value arrives in bf16 (from a bf16 linear); locations and weights are
    fp32. The sampling runs in fp32, so it equals the reference on the same (bf16-rounded) values."""
    value, loc, weights = _inputs(dtype=torch.float32)
    value = value.to(torch.bfloat16).requires_grad_(grad)
    with torch.autocast("cpu", dtype=torch.bfloat16), torch.set_grad_enabled(grad):
        out = multi_scale_deformable_attention(value, SHAPES, loc, weights)
    assert out.dtype == torch.float32
    slow = _reference(value.detach().double(), SHAPES, loc.double(), weights.double())
    torch.testing.assert_close(out.double(), slow, rtol=1e-6, atol=1e-6)


def test_prepared_value_table_gives_the_same_samples_and_is_checked(monkeypatch):
    """Layers that share value maps pass one value_table (inference); chunks of queries change nothing."""
    from bevpr.models.ops import deformable_attention as msda_mod

    value, loc, weights = _inputs(seed=7, nq=5)
    slow = _reference(value, SHAPES, loc, weights)
    table = msda_mod.value_table(value, SHAPES)
    with torch.no_grad():
        torch.testing.assert_close(multi_scale_deformable_attention(value, SHAPES, loc, weights, table=table), slow)
        monkeypatch.setattr(msda_mod, "_CHUNK_POINTS", 8)  # 2 x 2 x 2 x 2 = 16 points a query: one query a chunk
        torch.testing.assert_close(multi_scale_deformable_attention(value, SHAPES, loc, weights, table=table), slow)
        other = msda_mod.value_table(value[:1], SHAPES)
        with pytest.raises(ValueError, match="does not match value"):
            multi_scale_deformable_attention(value, SHAPES, loc, weights, table=other)
