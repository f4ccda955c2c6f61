"""Deformable BEV encoder (paper Sec. IV-C, Eqs. 3-4): BEVFormer-style spatial cross-attention.

One learned query per BEV cell (plus a learned positional embedding). Each query owns ``num_anchors``
3D anchors along its pillar (heights over ``z_range``), projected into every view with the
intrinsics of the images as given. Per head and anchor, ``num_points`` sampling offsets (feature-map
pixels) and attention logits are predicted from the query; the softmax is taken per head jointly over
anchors x points, over the anchors that view can see (an anchor behind the camera or outside the
image, or in a missing view, contributes nothing from that view). Each view processes only the
queries it sees (per-sample, vectorized gathering, padded to the longest view); a query's sum over
views is divided by the number of views that see at least one of its anchors (minimum 1). Then
output projection, residual + LayerNorm, FFN + LayerNorm; optional deformable self-attention over
the BEV first. No 3D volume is ever formed: memory grows with visible queries x samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from bevpr.geometry.camera import pixels_to_unit
from bevpr.models.encoders.common import (
    average_over_views,
    check_bev_inputs,
    pillar_points,
    project_to_views,
    rebatch_visible,
    view_average_plan,
)
from bevpr.models.ops.deformable_attention import multi_scale_deformable_attention, value_table
from bevpr.models.precision import as_fp32, fp32

OFFSET_INITS = ("detr", "centred")
QUERY_SHARINGS = ("cell", "radius")


def _direction_bias(heads: int, groups: int, points: int, first: int = 1) -> torch.Tensor:
    """Deformable-DETR offset init: per-head unit directions (max |component| = 1) x (point index + ``first``),
    in feature pixels. ``first=1`` is Deformable-DETR's (no point at the reference itself); ``first=0`` starts the
    first point of every head at the reference (the anchor's projection), the others 1 .. P-1 pixels away."""
    theta = torch.arange(heads, dtype=torch.float64) * (2.0 * math.pi / heads)
    d = torch.stack([theta.cos(), theta.sin()], -1)
    d = d / d.abs().max(-1, keepdim=True).values
    scale = torch.arange(first, points + first, dtype=torch.float64)
    bias = d[:, None, None, :] * scale[None, None, :, None]  # (heads, 1, points, 2)
    return bias.expand(heads, groups, points, 2).reshape(-1).float()


def _ref_expansion(heads: int, anchors: int, points: int) -> torch.Tensor:
    """(N_h * 2, heads * N_h * P * 2) 0/1 matrix: row (a, k) holds 1 at every offset column of anchor a and axis k,
    so ``ref @ E`` broadcasts each anchor's reference over heads and points as one small GEMM."""
    col = torch.arange(heads * anchors * points * 2).view(heads, anchors, points, 2)
    row = (torch.arange(anchors)[:, None] * 2 + torch.arange(2))[None, :, None, :]
    E = torch.zeros(anchors * 2, heads * anchors * points * 2)
    E[row.expand(heads, anchors, points, 2).reshape(-1), col.reshape(-1)] = 1.0
    return E


class _Views:
    """Per-forward geometry shared by all layers: which queries each view sees and where."""

    def __init__(self, ref, anchor_valid, index, keep, flat_index, plan, feat_hw):
        self.ref = ref  # (BV, L, N_h, 2) unit coordinates of the anchors' projections
        self.anchor_valid = anchor_valid  # (BV, L, N_h) bool (False on padding)
        self.index = index  # (BV, L) query index in [0, Q)
        self.keep = keep  # (BV, L) bool, False on padding
        self.flat_index = flat_index  # (BV, L) index into B * Q
        self.plan = plan  # view_average_plan: mean over the views that see >= 1 anchor
        self.feat_hw = feat_hw  # (h, w)
        self.table = None  # inference: the value maps' embedding-bag table, built once for all layers


class SpatialCrossAttention(nn.Module):
    """Deformable cross-attention from BEV queries to the image features of the views that see them."""

    def __init__(
        self, channels: int, num_heads: int, num_anchors: int, num_points: int, offset_init: str = "detr"
    ) -> None:
        super().__init__()
        if channels % num_heads:
            raise ValueError(f"channels {channels} must be divisible by num_heads {num_heads}")
        self.channels, self.heads, self.anchors, self.points = channels, num_heads, num_anchors, num_points
        self.sampling_offsets = nn.Linear(channels, num_heads * num_anchors * num_points * 2)
        self.attention_weights = nn.Linear(channels, num_heads * num_anchors * num_points)
        self.output_proj = nn.Linear(channels, channels)
        nn.init.zeros_(self.sampling_offsets.weight)
        with torch.no_grad():
            first = 0 if offset_init == "centred" else 1
            self.sampling_offsets.bias.copy_(_direction_bias(num_heads, num_anchors, num_points, first))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)
        # fixed by the layer's shape: built once, moved with the module, not saved
        self.register_buffer("ref_expansion", _ref_expansion(num_heads, num_anchors, num_points), persistent=False)

    def locations_and_weights(self, q_sel: torch.Tensor, views: _Views) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampling locations (BV, L, heads, N_h * P, 2) in [0, 1] and normalized weights (BV, L, heads, N_h * P)."""
        R, L, C = q_sel.shape
        H, A, P = self.heads, self.anchors, self.points
        h, w = views.feat_hw
        with fp32(q_sel.device):  # sampling locations and the softmax in fp32 whatever the precision
            q32 = as_fp32(q_sel).reshape(R * L, C)
            # loc = ref + offsets / (w, h), with the pixel-to-unit scale folded into the Linear and the reference
            # added by a K = 2 N_h GEMM: the broadcast add over heads and points was the slowest op of the
            # layer at inference (a 6-d broadcast with a trailing dimension of 2)
            lin = self.sampling_offsets
            scale = q32.new_tensor([1.0 / w, 1.0 / h]).repeat(H * A * P)  # (H * A * P * 2,)
            loc = torch.addmm(lin.bias * scale, q32, (lin.weight * scale[:, None]).t())
            loc = loc.addmm_(views.ref.reshape(R * L, A * 2).to(loc.dtype), self.ref_expansion.to(loc.dtype))
            logits = self.attention_weights(q32).view(R, L, H, A * P)
            # softmax per head over the anchors x points the view sees: exp(x - max) * mask / sum, by hand, as
            # torch's softmax over a last dimension of 8 is 3x slower than these few ops; the max is a constant
            # shift (no gradient); a query that sees no anchor gets weights 0 (its sum is clamped)
            mask = views.anchor_valid[:, :, None, :, None].expand(R, L, 1, A, P).reshape(R, L, 1, A * P)
            logits = logits.masked_fill(~mask, torch.finfo(logits.dtype).min)
            e = (logits - logits.detach().amax(-1, keepdim=True)).exp() * mask
            weights = e / e.sum(-1, keepdim=True).clamp_min(torch.finfo(e.dtype).tiny)
        return loc.view(R, L, H, A * P, 2), weights

    def forward(self, query: torch.Tensor, pos: torch.Tensor, value: torch.Tensor, views: _Views) -> torch.Tensor:
        """query (B, Q, C), positions (1, Q, C); value (BV, h*w, heads, C/heads) -> (B, Q, C)."""
        B, Q, C = query.shape
        # gather, then add the positions: no (B, Q, C) query + pos tensor lives through the sampling
        q_sel = F.embedding(views.flat_index, query.reshape(B * Q, C)) + F.embedding(views.index, pos.reshape(Q, C))
        loc, weights = self.locations_and_weights(q_sel, views)
        del q_sel  # (BV, L, C): not needed past the offsets and weights (autograd keeps what it needs)
        out = multi_scale_deformable_attention(
            value, [views.feat_hw], loc.unsqueeze(3), weights.unsqueeze(3), table=views.table
        )  # (BV, L, C); exactly 0 on padding (all weights 0)
        slots = average_over_views(out.reshape(-1, C), views.plan).view(B, Q, C)
        return self.output_proj(slots)


class BEVSelfAttention(nn.Module):
    """Deformable self-attention over the BEV grid (one level, ``num_points`` per head)."""

    def __init__(self, channels: int, num_heads: int, num_points: int, grid_size: int) -> None:
        super().__init__()
        self.heads, self.points, self.grid_size = num_heads, num_points, grid_size
        self.value_proj = nn.Linear(channels, channels)
        self.sampling_offsets = nn.Linear(channels, num_heads * num_points * 2)
        self.attention_weights = nn.Linear(channels, num_heads * num_points)
        self.output_proj = nn.Linear(channels, channels)
        nn.init.zeros_(self.sampling_offsets.weight)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(_direction_bias(num_heads, 1, num_points))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)
        # reference (x, y) = (column, row) cell centres in [0, 1] for query q = i * Y + j
        c = (torch.arange(grid_size, dtype=torch.float32) + 0.5) / grid_size
        ii, jj = torch.meshgrid(c, c, indexing="ij")
        self.register_buffer("ref", torch.stack([jj, ii], -1).view(-1, 2), persistent=False)

    def forward(self, query: torch.Tensor, query_pos: torch.Tensor) -> torch.Tensor:
        B, Q, C = query.shape
        H, P, S = self.heads, self.points, self.grid_size
        value = self.value_proj(query).view(B, Q, H, C // H)
        with fp32(query.device):  # sampling locations and the softmax in fp32 whatever the precision
            qp = as_fp32(query_pos)
            offsets = self.sampling_offsets(qp).view(B, Q, H, 1, P, 2) / S
            loc = self.ref[None, :, None, None, None, :] + offsets
            weights = self.attention_weights(qp).view(B, Q, H, P).softmax(-1).view(B, Q, H, 1, P)
        return self.output_proj(multi_scale_deformable_attention(value, [(S, S)], loc, weights))


class DeformableBEVLayer(nn.Module):
    """[self-attention + norm] -> spatial cross-attention + residual + norm -> FFN + residual + norm."""

    def __init__(self, channels, num_heads, num_anchors, num_points, ffn_channels, grid_size,
                 self_attention, self_attention_points, dropout, offset_init="detr") -> None:  # fmt: skip
        super().__init__()
        self.self_attn = (
            BEVSelfAttention(channels, num_heads, self_attention_points, grid_size) if self_attention else None
        )
        self.norm_sa = nn.LayerNorm(channels) if self_attention else None
        self.cross_attn = SpatialCrossAttention(channels, num_heads, num_anchors, num_points, offset_init)
        self.norm_ca = nn.LayerNorm(channels)
        self.ffn = nn.Sequential(
            nn.Linear(channels, ffn_channels), nn.ReLU(inplace=True), nn.Dropout(dropout),
            nn.Linear(ffn_channels, channels),
        )  # fmt: skip
        self.norm_ffn = nn.LayerNorm(channels)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query, pos, value, views: _Views):
        if self.self_attn is not None:
            query = self.norm_sa(query + self.dropout(self.self_attn(query, query + pos)))
        query = self.norm_ca(query + self.dropout(self.cross_attn(query, pos, value, views)))
        return self.norm_ffn(query + self.dropout(self.ffn(query)))


class DeformableBEVEncoder(nn.Module):
    """Learned-query BEV encoder with deformable spatial cross-attention.

    Args:
        in_channels: channels of the image features (the backbone's ``out_channels``).
        out_channels: query / BEV channels (the embedding width).
        bev_range: half side r of the BEV square, metres.
        z_range: (z_min, z_max) anchor heights in the body frame, metres.
        grid_size: X = Y BEV cells (one query each).
        num_anchors: height anchors N_h per query (centres of equal slices of ``z_range``).
        num_heads: attention heads.
        num_points: sampling points per head and anchor.
        num_layers: encoder layers.
        ffn_channels: hidden width of the FFN.
        self_attention: add deformable self-attention over the BEV in every layer.
        self_attention_points: sampling points per head of the self-attention.
        dropout: dropout rate.
        rebatch: process per view only the queries it sees (default). ``False`` sends every query
            through every view (same result, for benchmarks and tests).
        query_sharing: ``cell`` (default, BEVFormer and the paper: one learned query and position per cell) or
            ``radius``: one per distinct distance of a cell from the body origin, shared by the cells of that
            ring, so the BEV rotates with the rig (yaw-equivariant on a symmetric rig, which the DFT descriptor's
            rotation invariance relies on; experiments/results/deformable_review.md, finding 1).
        offset_init: ``detr`` (default, Deformable-DETR: the points of a head start 1 .. P feature pixels from the
            anchor's projection) or ``centred`` (0 .. P-1: each head's first point starts at the projection
            itself, as the vanilla encoder samples; finding 2).

    ``forward(features (B, V, C, h, w), batch) -> (B, out_channels, X, Y)``.
    """

    input = "images"

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        bev_range: float,
        z_range: Sequence[float],
        grid_size: int = 32,
        num_anchors: int = 4,
        num_heads: int = 4,
        num_points: int = 2,
        num_layers: int = 2,
        ffn_channels: int | None = None,
        self_attention: bool = False,
        self_attention_points: int = 4,
        dropout: float = 0.0,
        rebatch: bool = True,
        query_sharing: str = "cell",
        offset_init: str = "detr",
    ) -> None:
        super().__init__()
        if query_sharing not in QUERY_SHARINGS:
            raise ValueError(f"encoder.query_sharing: expected one of {QUERY_SHARINGS}, got {query_sharing!r}")
        if offset_init not in OFFSET_INITS:
            raise ValueError(f"encoder.offset_init: expected one of {OFFSET_INITS}, got {offset_init!r}")
        self.query_sharing, self.offset_init = query_sharing, offset_init
        self.in_channels = int(in_channels)
        self.out_channels = C = int(out_channels)
        self.bev_range = float(bev_range)
        self.z_range = (float(z_range[0]), float(z_range[1]))
        self.grid_size = int(grid_size)
        self.num_anchors = int(num_anchors)
        self.num_heads = int(num_heads)
        self.num_points = int(num_points)
        self.rebatch = bool(rebatch)
        Q = self.grid_size**2
        self.register_buffer(
            "anchors", pillar_points(self.grid_size, self.bev_range, self.z_range, self.num_anchors).float(),
            persistent=False,
        )  # (Q, N_h, 3), query q = i * Y + j; fixed, computed once  # fmt: skip
        if query_sharing == "radius":
            # ring of cell q = i * Y + j: its squared distance from the origin in cell units (exact: (k + 1/2)^2 is a
            # multiple of 1/4), so every rotation by 90 deg maps a cell onto one of the same ring
            c = torch.arange(self.grid_size, dtype=torch.float64) - (self.grid_size - 1) / 2
            _, ring = torch.unique((c[:, None] ** 2 + c[None, :] ** 2).reshape(-1), return_inverse=True)
            self.register_buffer("query_row", ring, persistent=False)  # (Q,) long: row of the query tables
            rows = int(ring.max()) + 1  # 32 x 32 grid: 109 rings
        else:
            self.query_row = None
            rows = Q
        self.query = nn.Parameter(0.1 * torch.randn(rows, C))  # (rows, C) learned queries
        self.pos = nn.Parameter(0.1 * torch.randn(rows, C))  # (rows, C) learned positional embeddings
        self.value_proj = nn.Linear(self.in_channels, C)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        ffn = int(ffn_channels) if ffn_channels else 2 * C
        self.layers = nn.ModuleList(
            DeformableBEVLayer(C, self.num_heads, self.num_anchors, self.num_points, ffn, self.grid_size,
                               bool(self_attention), int(self_attention_points), float(dropout), offset_init)
            for _ in range(int(num_layers))
        )  # fmt: skip

    def query_tables(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-cell learned queries and positions, each (Q, C), cell q = i * Y + j (rows shared by a ring under
        ``query_sharing=radius``)."""
        if self.query_row is None:
            return self.query, self.pos
        return self.query[self.query_row], self.pos[self.query_row]

    # -- geometry ---------------------------------------------------------------------------------
    def reference_points(self, batch: Mapping[str, torch.Tensor], image_hw: tuple[int, int], dtype=torch.float32):
        """Anchor projections: unit (x, y) (B, V, Q, N_h, 2) (mmcv convention) and validity (B, V, Q, N_h)."""
        Q, A = self.anchors.shape[:2]
        uv, valid = project_to_views(self.anchors.view(-1, 3), batch, image_hw, dtype)
        B, V = valid.shape[:2]
        return pixels_to_unit(uv, image_hw).view(B, V, Q, A, 2), valid.view(B, V, Q, A)

    def _views(self, batch, image_hw, feat_hw, dtype) -> _Views:
        ref, valid = self.reference_points(batch, image_hw, dtype)
        B, V, Q, A = valid.shape
        seen = valid.any(-1)  # (B, V, Q): the view sees >= 1 anchor of the query
        if self.rebatch:
            index, keep = rebatch_visible(seen.view(B * V, Q))  # per sample and view
        else:
            index = torch.arange(Q, device=seen.device).expand(B * V, Q)
            keep = torch.ones(B * V, Q, dtype=torch.bool, device=seen.device)
        ref_sel = torch.gather(ref.view(B * V, Q, A * 2), 1, index[..., None].expand(-1, -1, A * 2))
        valid_sel = torch.gather(valid.view(B * V, Q, A), 1, index[..., None].expand(-1, -1, A)) & keep[..., None]
        flat = index + (torch.arange(B * V, device=index.device) // V * Q)[:, None]
        L = index.shape[1]
        plan = view_average_plan(seen, index)
        return _Views(ref_sel.view(B * V, L, A, 2), valid_sel, index, keep, flat, plan, feat_hw)

    def _value(self, features: torch.Tensor) -> torch.Tensor:
        B, V, Cin, h, w = features.shape
        v = self.value_proj(features.permute(0, 1, 3, 4, 2).reshape(B * V, h * w, Cin))
        return v.view(B * V, h * w, self.num_heads, self.out_channels // self.num_heads)

    # -- forward ----------------------------------------------------------------------------------
    def forward(self, features: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B, V, C_in, h, w) features -> Cartesian BEV (B, out_channels, X, Y)."""
        image_hw = check_bev_inputs(features, batch)
        B = features.shape[0]
        views = self._views(batch, image_hw, tuple(features.shape[-2:]), features.dtype)
        value = self._value(features)
        if not torch.is_grad_enabled():  # inference: every layer samples the same value maps
            views.table = value_table(value, [views.feat_hw])
            # From here the padded table holds the values; the layers need the projected maps only for their
            # shape (checked against the table). A zero-stride stand-in of that shape frees them, so they are
            # not live beside their padded copy at the encoder's memory peak (the sampling's index and weight
            # tensors): 0.56 of 4.3 MiB at the synthetic setting (docs/performance.md, "Fourth round").
            value = value.new_zeros(()).expand(value.shape)
        query, pos = self.query_tables()
        query, pos = query.unsqueeze(0).expand(B, -1, -1), pos.unsqueeze(0)
        for layer in self.layers:
            query = layer(query, pos, value, views)
        S = self.grid_size
        return query.transpose(1, 2).reshape(B, self.out_channels, S, S)

    @torch.no_grad()
    def sample_anchor_features(self, features: torch.Tensor, batch: Mapping[str, torch.Tensor], layer: int = 0):
        """Per-point samples of the first cross-attention (for tests and inspection, not used in training).

        Uses the ``layer``-th cross-attention's offsets predicted from the initial queries.
        Returns (B, V, Q, heads, N_h * P, C / heads) projected-value samples (0 where the view does not
        see the query) and the anchor validity (B, V, Q, N_h).
        """
        image_hw = check_bev_inputs(features, batch)
        B, V = features.shape[:2]
        views = self._views(batch, image_hw, tuple(features.shape[-2:]), features.dtype)
        value = self._value(features)
        ca = self.layers[layer].cross_attn
        query, pos = self.query_tables()
        Q, C = query.shape
        q_sel = (query + pos)[views.index]  # (BV, L, C)
        loc, _ = ca.locations_and_weights(q_sel, views)  # (BV, L, H, N, 2)
        R, L, H, N, _ = loc.shape
        # one query per sampling point with a unit weight: MSDA returns the sample itself
        pts = loc.permute(0, 1, 3, 2, 4).reshape(R, L * N, H, 1, 1, 2)
        ones = pts.new_ones(R, L * N, H, 1, 1)
        s = multi_scale_deformable_attention(value, [views.feat_hw], pts, ones)  # (R, L*N, H*Ch)
        s = s.view(R, L, N, H, C // H).transpose(2, 3) * views.keep[:, :, None, None, None]
        dense = s.new_zeros(R, Q, H, N, C // H)
        dense.scatter_add_(1, views.index[:, :, None, None, None].expand_as(s).contiguous(), s)
        _, valid = self.reference_points(batch, image_hw, features.dtype)
        return dense.view(B, V, Q, H, N, C // H), valid
