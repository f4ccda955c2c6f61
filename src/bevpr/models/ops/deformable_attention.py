"""Multi-scale deformable attention core (Deformable-DETR / BEVFormer), pure PyTorch.

Semantics follow ``mmcv.ops.multi_scale_deform_attn.multi_scale_deformable_attn_pytorch``
(docs/design.md): sampling locations are (x, y) normalized to [0, 1] over
each level's full feature map, (0, 0) the top-left *corner* and (1, 1) the bottom-right corner;
sampling is bilinear with zero padding and ``align_corners=False``, i.e. the continuous pixel
coordinate is ``x * W - 0.5`` (pixel centres at integers) and taps outside the map read 0. The
attention weights are used as given (callers normalize them, usually a softmax per head jointly
over levels x points). Runs on CPU; no compiled extension is needed.

Three implementations with identical results (up to float summation order):
- :func:`multi_scale_deformable_attention_embedding_bag`: each sampling point becomes its four
  bilinear taps, and one ``F.embedding_bag(mode="sum", per_sample_weights=...)`` per call gathers and
  sums the value rows of all taps of a (query, head) with weight = attention weight x bilinear
  coefficient (0 for taps outside the map). The (queries x points x channels) tensor of samples is
  never formed: memory is O(queries x heads x levels x points x 4) indices and weights (int32/float),
  and on CPU it runs about twice as fast as the ``grid_sample`` formulation.
- :func:`multi_scale_deformable_attention_grid_sample`: mmcv's ``grid_sample`` formulation.
- :func:`multi_scale_deformable_attention_matmul`: the sampling as a dense matrix. Per (sample, head)
  the bilinear taps x attention weights are scattered into a (queries x keys) matrix S, and the output
  is one batched GEMM S @ V; its backward is two GEMMs and a gather. Memory is bs x heads x queries x
  keys floats: it pays where feature maps are small (keys of the order of points x channels, e.g. a
  12 x 24 or 14 x 24 map), which is the case of both the synthetic and the paper's NCLT setting.
:func:`multi_scale_deformable_attention` (what the models call) picks the fastest measured on CPU
(``experiments/bench_msda.py``): when autograd records, the matmul formulation where S is at most
twice the grid_sample formulation's per-point sample tensor, else grid_sample; without autograd
(inference) the embedding bag.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from bevpr.models.precision import as_fp32

_PAD = 2  # zero border of the value maps in the embedding-bag formulation
_CHUNK_POINTS = 1 << 19  # sampling points per embedding-bag call (bounds temporary memory, not results)


def _shapes_as_list(spatial_shapes: torch.Tensor | list | tuple) -> list[tuple[int, int]]:
    if isinstance(spatial_shapes, torch.Tensor):
        spatial_shapes = spatial_shapes.tolist()
    return [(int(h), int(w)) for h, w in spatial_shapes]


def _check(value, spatial_shapes, sampling_locations, attention_weights) -> list[tuple[int, int]]:
    shapes = _shapes_as_list(spatial_shapes)
    bs, num_keys, heads, ch = value.shape
    _, nq, heads_l, levels, points, _ = sampling_locations.shape
    if heads_l != heads or levels != len(shapes):
        raise ValueError(
            f"sampling_locations {tuple(sampling_locations.shape)} does not match value heads={heads} "
            f"and {len(shapes)} levels"
        )
    if num_keys != sum(h * w for h, w in shapes):
        raise ValueError(f"value has {num_keys} keys but spatial_shapes {shapes} sum to a different count")
    if attention_weights.shape != sampling_locations.shape[:-1]:
        raise ValueError(
            f"attention_weights {tuple(attention_weights.shape)} must be {tuple(sampling_locations.shape[:-1])}"
        )
    return shapes


def multi_scale_deformable_attention(
    value: torch.Tensor,
    spatial_shapes: torch.Tensor | list | tuple,
    sampling_locations: torch.Tensor,
    attention_weights: torch.Tensor,
    table: ValueTable | None = None,
) -> torch.Tensor:
    """Multi-scale deformable attention core with mmcv semantics (see the module docstring).

    Args:
        value: (bs, sum_l H_l * W_l, heads, C_h); levels concatenated in order, each flattened
            row-major (index y * W_l + x).
        spatial_shapes: (levels, 2) as (H_l, W_l); a long tensor or a list of pairs.
        sampling_locations: (bs, queries, heads, levels, points, 2) as (x, y) in [0, 1].
        attention_weights: (bs, queries, heads, levels, points), not normalized here.
        table: optional :func:`value_table` of this ``value`` (inference only): layers that attend to the same
            value maps build the padded table once instead of once per call; ignored when autograd records.

    Returns:
        (bs, queries, heads * C_h).

    Dispatch (same result): when autograd records (training), the matmul formulation where its
    (queries x keys) matrix is at most twice the per-point sample tensor of the ``grid_sample``
    formulation (keys <= 2 x levels x points x C_h), else ``grid_sample`` (its backward beats the
    embedding bag's sort-based one); without autograd (inference) the embedding bag, which forms
    neither tensor. Computed in fp32 with autocast off (the inputs are cast), also inside a bf16-mixed
    model.
    """
    if torch.is_grad_enabled() and (
        value.requires_grad or sampling_locations.requires_grad or attention_weights.requires_grad
    ):
        _, num_keys, _, ch = value.shape
        levels, points = sampling_locations.shape[3:5]
        use_matmul = num_keys <= 2 * levels * points * ch
        impl = multi_scale_deformable_attention_matmul if use_matmul else multi_scale_deformable_attention_grid_sample
        value, extra = as_fp32(value), {}
    else:  # the embedding bag casts the value while building its table (or takes the prepared one)
        impl, extra = multi_scale_deformable_attention_embedding_bag, {"table": table}
    with torch.autocast(value.device.type, enabled=False):  # sampling in fp32 whatever the model's precision
        return impl(value, spatial_shapes, as_fp32(sampling_locations), as_fp32(attention_weights), **extra)


class ValueTable(NamedTuple):
    """The embedding-bag formulation's value maps: every level zero-padded by ``_PAD`` pixels on each side and
    flattened, one row per (sample, head, padded pixel): row (b * heads + m) * keys_padded + start_l +
    (y + PAD) * (W_l + 2 PAD) + (x + PAD). At least fp32 (bf16 / fp16 values are cast)."""

    rows: torch.Tensor  # (bs * heads * keys_padded, C_h)
    keys_padded: int
    shapes: list[tuple[int, int]]
    value_shape: tuple[int, int, int, int]  # (bs, keys, heads, C_h) of the value it was built from


def value_table(value: torch.Tensor, spatial_shapes: torch.Tensor | list | tuple) -> ValueTable:
    """Padded, flattened fp32 value maps for :func:`multi_scale_deformable_attention_embedding_bag`.

    ``value`` (bs, sum_l H_l * W_l, heads, C_h). Written straight into its (bs, heads, pixel, C_h) layout, so the
    copy runs along contiguous channels (a transposed copy of the padded maps was the slowest op of inference).
    """
    shapes = _shapes_as_list(spatial_shapes)
    bs, num_keys, heads, ch = value.shape
    if num_keys != sum(h * w for h, w in shapes):
        raise ValueError(f"value has {num_keys} keys but spatial_shapes {shapes} sum to a different count")
    sizes = [(h + 2 * _PAD) * (w + 2 * _PAD) for h, w in shapes]
    table = value.new_zeros(bs, heads, sum(sizes), ch, dtype=torch.promote_types(value.dtype, torch.float32))
    off = 0
    for v_l, (h, w), size in zip(value.split([h * w for h, w in shapes], dim=1), shapes, sizes):
        dst = table[:, :, off : off + size].view(bs, heads, h + 2 * _PAD, w + 2 * _PAD, ch)
        dst[:, :, _PAD : _PAD + h, _PAD : _PAD + w] = v_l.view(bs, h, w, heads, ch).permute(0, 3, 1, 2, 4)
        off += size
    return ValueTable(table.view(-1, ch), sum(sizes), shapes, (bs, num_keys, heads, ch))


def multi_scale_deformable_attention_embedding_bag(
    value: torch.Tensor,
    spatial_shapes: torch.Tensor | list | tuple,
    sampling_locations: torch.Tensor,
    attention_weights: torch.Tensor,
    table: ValueTable | None = None,
) -> torch.Tensor:
    """Weighted sum of bilinear samples of multi-level value maps (mmcv semantics).

    Args:
        value: (bs, sum_l H_l * W_l, heads, C_h); levels concatenated in order, each flattened
            row-major (index y * W_l + x).
        spatial_shapes: (levels, 2) as (H_l, W_l); a long tensor or a list of pairs.
        sampling_locations: (bs, queries, heads, levels, points, 2) as (x, y) in [0, 1] ((0, 0) the
            top-left corner of the map, (1, 1) the bottom-right corner).
        attention_weights: (bs, queries, heads, levels, points), not normalized here.
        table: :func:`value_table` of ``value``, if already built (then ``value`` is only checked against it).

    Returns:
        (bs, queries, heads * C_h): per head, the sum over levels and points of weight * bilinear
        sample (zero padding, ``align_corners=False``), heads concatenated along channels.
        Differentiable in all three tensor inputs.
    """
    shapes = _check(value, spatial_shapes, sampling_locations, attention_weights)
    bs, num_keys, heads, ch = value.shape
    _, nq, _, levels, points, _ = sampling_locations.shape
    if table is None:
        table = value_table(value, shapes)
    elif table.value_shape != tuple(value.shape) or table.shapes != shapes:
        raise ValueError(
            f"value table of {table.value_shape} / {table.shapes} does not match value {tuple(value.shape)} / {shapes}"
        )
    keys_padded, table = table.keys_padded, table.rows
    per_query = bs * heads * levels * points
    if nq * per_query <= _CHUNK_POINTS or nq == 1:
        out = _embedding_bag_core(table, keys_padded, shapes, sampling_locations, attention_weights)
    else:  # bound the per-tap temporaries (indices, weights, embedding_bag's offset2bag) by chunks of queries
        step = max(_CHUNK_POINTS // per_query, 1)
        out = torch.cat(
            [
                _embedding_bag_core(
                    table, keys_padded, shapes, sampling_locations[:, s : s + step], attention_weights[:, s : s + step]
                ).view(bs, -1, heads * ch)
                for s in range(0, nq, step)
            ],
            dim=1,
        )
    return out.view(bs, nq, heads * ch)


def _embedding_bag_core(table, keys_padded, shapes, sampling_locations, attention_weights) -> torch.Tensor:
    """(bs * nq * heads, C_h) for one chunk of queries; ``table`` from the padded value maps.

    Per axis on (bs, nq, heads, levels, points) tensors, each temporary dropped as soon as it is used: at
    inference the per-tap indices and weights are the largest tensors of the deformable encoder.
    """
    bs, nq, heads, levels, points, _ = sampling_locations.shape
    idt = torch.int32 if table.shape[0] < 2**31 else torch.int64
    dev, dt = table.device, table.dtype
    hw = torch.tensor(shapes, device=dev)
    wp = hw[:, 1] + 2 * _PAD  # padded widths (levels,)
    sizes = (hw[:, 0] + 2 * _PAD) * wp
    H_l, W_l = hw[:, :1].to(dt), hw[:, 1:].to(dt)  # (levels, 1): broadcast over points

    def split(coord: torch.Tensor, size: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # continuous pixel coordinate (align_corners=False): u * size - 0.5, clamped to [-1.5, size + 0.5]: a
        # location beyond it has both taps outside the map (result and gradient 0), as after the clamp
        p = torch.minimum((coord * size).sub_(0.5).clamp_(min=-1.5), size + 0.5)
        p0 = p.floor()
        return p0, p - p0

    x0, fx = split(sampling_locations[..., 0], W_l)
    y0, fy = split(sampling_locations[..., 1], H_l)
    ay1 = attention_weights * fy
    ay0 = attention_weights - ay1
    del fy
    gx = 1.0 - fx
    factors = ((ay0, gx), (ay0, fx), (ay1, gx), (ay1, fx))  # taps 00, 01, 10, 11
    if torch.is_grad_enabled() and (sampling_locations.requires_grad or attention_weights.requires_grad):
        weight = torch.stack([a * b for a, b in factors], dim=-1)
    else:  # inference: the products written into the weight tensor, no four temporaries beside it
        weight = ay0.new_empty((*ay0.shape, 4))
        for k, (a, b) in enumerate(factors):
            torch.mul(a, b, out=weight[..., k])
        del a, b
    del factors, ay0, ay1, gx, fx
    base = torch.arange(bs, device=dev)[:, None] * heads + torch.arange(heads, device=dev)  # (bs, heads)
    base = (base * keys_padded)[:, None, :, None, None]  # (bs, 1, heads, 1, 1)
    start = (torch.cumsum(sizes, 0) - sizes + _PAD * wp + _PAD)[:, None]  # (levels, 1): pixel (0, 0)
    corner = torch.addcmul(x0.to(idt), y0.to(idt), wp[:, None].to(idt)).add_((start + base).to(idt))
    del x0, y0
    taps = torch.stack([torch.zeros_like(wp), torch.ones_like(wp), wp, wp + 1], -1)[:, None, :].to(idt)
    index = corner.unsqueeze(-1) + taps  # (bs, nq, heads, levels, points, 4)
    del corner
    return F.embedding_bag(
        index.view(bs * nq * heads, levels * points * 4),
        table,
        per_sample_weights=weight.view(bs * nq * heads, levels * points * 4),
        mode="sum",
    )


def multi_scale_deformable_attention_grid_sample(
    value: torch.Tensor,
    spatial_shapes: torch.Tensor | list | tuple,
    sampling_locations: torch.Tensor,
    attention_weights: torch.Tensor,
) -> torch.Tensor:
    """:func:`multi_scale_deformable_attention` by mmcv's ``grid_sample`` formulation.

    Args:
        value: (bs, sum_l H_l * W_l, heads, C_h); levels concatenated in order, each flattened
            row-major (index y * W_l + x).
        spatial_shapes: (levels, 2) as (H_l, W_l); a long tensor or a list of pairs.
        sampling_locations: (bs, queries, heads, levels, points, 2) as (x, y) in [0, 1].
        attention_weights: (bs, queries, heads, levels, points), not normalized here.

    Returns:
        (bs, queries, heads * C_h): per head, the sum over levels and points of weight * sample,
        heads concatenated along channels.
    """
    shapes = _check(value, spatial_shapes, sampling_locations, attention_weights)
    bs, _, heads, ch = value.shape
    _, nq, _, levels, points, _ = sampling_locations.shape
    value_levels = value.split([h * w for h, w in shapes], dim=1)
    grids = 2.0 * sampling_locations - 1.0
    samples = []
    for level, (h, w) in enumerate(shapes):
        # (bs, h*w, heads, ch) -> (bs*heads, ch, h, w)
        v = value_levels[level].permute(0, 2, 3, 1).reshape(bs * heads, ch, h, w)
        # (bs, nq, heads, points, 2) -> (bs*heads, nq, points, 2)
        g = grids[:, :, :, level].transpose(1, 2).reshape(bs * heads, nq, points, 2)
        samples.append(F.grid_sample(v, g, mode="bilinear", padding_mode="zeros", align_corners=False))
    # (bs*heads, ch, nq, levels*points)
    sampled = samples[0] if levels == 1 else torch.cat(samples, dim=-1)
    weights = attention_weights.transpose(1, 2).reshape(bs * heads, 1, nq, levels * points)
    out = (sampled * weights).sum(-1)  # (bs*heads, ch, nq)
    return out.view(bs, heads * ch, nq).transpose(1, 2).contiguous()


def multi_scale_deformable_attention_matmul(
    value: torch.Tensor,
    spatial_shapes: torch.Tensor | list | tuple,
    sampling_locations: torch.Tensor,
    attention_weights: torch.Tensor,
) -> torch.Tensor:
    """:func:`multi_scale_deformable_attention` as a batched GEMM with a dense sampling matrix.

    Args:
        value: (bs, sum_l H_l * W_l, heads, C_h); levels concatenated in order, each flattened
            row-major (index y * W_l + x).
        spatial_shapes: (levels, 2) as (H_l, W_l); a long tensor or a list of pairs.
        sampling_locations: (bs, queries, heads, levels, points, 2) as (x, y) in [0, 1].
        attention_weights: (bs, queries, heads, levels, points), not normalized here.

    Returns:
        (bs, queries, heads * C_h). Each point's four bilinear taps (zero padding: a tap outside the
        map gets weight 0, ``align_corners=False``) times its attention weight are summed into
        S (bs, heads, queries, keys); the output is S @ value per (sample, head). Differentiable in
        all three inputs (the backward is S^T @ grad, grad @ value^T gathered at the taps).
    """
    shapes = _check(value, spatial_shapes, sampling_locations, attention_weights)
    bs, num_keys, heads, ch = value.shape
    nq, levels, points = sampling_locations.shape[1], sampling_locations.shape[3], sampling_locations.shape[4]
    dt = sampling_locations.dtype
    hw = torch.tensor(shapes, device=value.device, dtype=dt)  # (levels, 2) as (H, W), integral floats
    H_l, W_l = hw[:, :1], hw[:, 1:]  # (levels, 1): broadcast over points
    start = torch.cumsum(H_l * W_l, 0) - H_l * W_l  # (levels, 1) first key of each level
    # Per axis, not per (tap, axis): the four taps' validity and clamped keys come from x0 / y0 alone, so the
    # elementwise work runs on (..., levels, points) tensors instead of 8x larger (..., points, 4, 2) ones.
    # Pixel indices stay in float (exact integers far beyond any key count) until the one cast of the keys.
    # (bs, heads, queries, levels, points): the matrix rows are (sample, head, query)
    loc = sampling_locations.permute(0, 2, 1, 3, 4, 5)
    px = loc[..., 0] * W_l - 0.5  # align_corners=False: pixel centres at integers
    py = loc[..., 1] * H_l - 0.5
    x0, y0 = px.floor(), py.floor()
    fx, fy = px - x0, py - y0
    # zero padding: a tap outside the map gets weight 0 (its key is clamped to any valid one)
    wx0 = (1.0 - fx) * ((x0 >= 0) & (x0 < W_l))
    wx1 = fx * ((x0 >= -1) & (x0 < W_l - 1))
    a = attention_weights.permute(0, 2, 1, 3, 4)  # (bs, heads, queries, levels, points)
    ay0 = a * (1.0 - fy) * ((y0 >= 0) & (y0 < H_l))
    ay1 = a * fy * ((y0 >= -1) & (y0 < H_l - 1))
    tap_weight = torch.stack([ay0 * wx0, ay0 * wx1, ay1 * wx0, ay1 * wx1], -1)  # taps 00, 01, 10, 11
    xc0, xc1 = torch.minimum(x0.clamp(min=0), W_l - 1), torch.minimum((x0 + 1).clamp(min=0), W_l - 1)
    r0 = start + torch.minimum(y0.clamp(min=0), H_l - 1) * W_l
    r1 = start + torch.minimum((y0 + 1).clamp(min=0), H_l - 1) * W_l
    key = torch.stack([r0 + xc0, r0 + xc1, r1 + xc0, r1 + xc1], -1).long()  # (..., levels, points, 4)
    taps = levels * points * 4
    S = tap_weight.new_zeros(bs, heads, nq, num_keys).scatter_add_(
        -1, key.reshape(bs, heads, nq, taps), tap_weight.reshape(bs, heads, nq, taps)
    )
    out = torch.matmul(S, value.permute(0, 2, 1, 3))  # (bs, heads, queries, C_h)
    return out.permute(0, 2, 1, 3).reshape(bs, nq, heads * ch)
