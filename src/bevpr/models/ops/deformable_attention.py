"""Multi-scale deformable attention core (Deformable-DETR / BEVFormer), pure PyTorch.

Semantics follow ``mmcv.ops.multi_scale_deform_attn.multi_scale_deformable_attn_pytorch``
(DESIGN.md, reference/datasets.md Part 3): sampling locations are (x, y) normalized to [0, 1] over
each level's full feature map, (0, 0) the top-left *corner* and (1, 1) the bottom-right corner;
sampling is bilinear with zero padding and ``align_corners=False``, i.e. the continuous pixel
coordinate is ``x * W - 0.5`` (pixel centres at integers) and taps outside the map read 0. The
attention weights are used as given (callers normalize them, usually a softmax per head jointly
over levels x points). Runs on CPU; no compiled extension is needed.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _shapes_as_list(spatial_shapes: torch.Tensor | list | tuple) -> list[tuple[int, int]]:
    if isinstance(spatial_shapes, torch.Tensor):
        spatial_shapes = spatial_shapes.tolist()
    return [(int(h), int(w)) for h, w in spatial_shapes]


def multi_scale_deformable_attention(
    value: torch.Tensor,
    spatial_shapes: torch.Tensor | list | tuple,
    sampling_locations: torch.Tensor,
    attention_weights: torch.Tensor,
) -> torch.Tensor:
    """Weighted sum of bilinear samples of multi-level value maps.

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
            f"attention_weights {tuple(attention_weights.shape)} must be "
            f"{tuple(sampling_locations.shape[:-1])}"
        )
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
