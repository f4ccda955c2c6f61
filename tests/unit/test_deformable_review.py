"""Checks behind experiments/results/deformable_review.md (deformable BEV encoder vs the paper / BEVFormer).

The default rig is four-fold symmetric: a 90 deg body yaw permutes its cameras, so feeding the views' features
shifted by one camera must give the BEV rotated by 90 deg if the encoder is yaw-equivariant (what the DFT's
rotation invariance of the descriptor relies on)."""

import pytest
import torch

from bevpr.data import keys
from bevpr.data.synthetic.rigs import build_rig
from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder
from bevpr.models.encoders.vanilla_bev import VanillaBEVEncoder

H, W, C, S = 96, 192, 16, 12
COMMON = {"in_channels": C, "out_channels": C, "bev_range": 32.0, "z_range": (0.0, 8.0), "grid_size": S}


@pytest.fixture(scope="module")
def rig():
    r = build_rig("default", (H, W))
    K = torch.as_tensor(r.intrinsics(), dtype=torch.float32)[None]
    T = torch.as_tensor(r.extrinsics(), dtype=torch.float32)[None]
    batch = {keys.IMAGES: torch.zeros(1, K.shape[1], 3, H, W), keys.INTRINSICS: K, keys.T_BODY_CAM: T}
    torch.manual_seed(0)
    return batch, torch.randn(1, K.shape[1], C, H // 8, W // 8)


def _equivariance_error(enc, batch, feats) -> float:
    with torch.no_grad():
        a, b = enc(feats, batch), enc(torch.roll(feats, 1, dims=1), batch)
    return min(float((b - torch.rot90(a, k, dims=(-2, -1))).norm() / a.norm()) for k in range(4))


def _radial(enc: DeformableBEVEncoder) -> None:
    """The proposed fix, applied to the parameters: queries / positions a function of the cell's radius only."""
    c = torch.arange(enc.grid_size) - (enc.grid_size - 1) / 2
    _, ring = torch.unique((c[:, None] ** 2 + c[None, :] ** 2).reshape(-1), return_inverse=True)
    with torch.no_grad():
        for p in (enc.query, enc.pos):
            mean = torch.zeros(int(ring.max()) + 1, p.shape[1]).index_add_(0, ring, p) / torch.bincount(ring)[:, None]
            p.copy_(mean[ring])


def test_attention_weights_sum_to_one_over_the_visible_anchors(rig):
    batch, feats = rig
    torch.manual_seed(1)
    enc = DeformableBEVEncoder(**COMMON, num_anchors=4, num_points=2)
    ca = enc.layers[0].cross_attn
    with torch.no_grad():
        ca.attention_weights.weight.normal_()  # non-uniform weights
        views = enc._views(batch, (H, W), tuple(feats.shape[-2:]), feats.dtype)
        q_sel = (enc.query + enc.pos)[views.index]
        _, w = ca.locations_and_weights(q_sel, views)  # (BV, L, heads, A * P)
    valid = views.anchor_valid.repeat_interleave(2, dim=-1)[:, :, None, :].expand_as(w)
    rows = views.anchor_valid.any(-1)
    torch.testing.assert_close(w.sum(-1)[rows], torch.ones_like(w.sum(-1)[rows]))
    assert float(w[~valid].abs().max()) == 0.0  # anchors the view does not see get no weight


def test_vanilla_projection_and_radial_deformable_are_yaw_equivariant(rig):
    batch, feats = rig
    torch.manual_seed(2)
    vanilla = VanillaBEVEncoder(**COMMON, num_heights=8, compress_kernel=1, num_refine=0)
    assert _equivariance_error(vanilla, batch, feats) < 1e-5
    deformable = DeformableBEVEncoder(**COMMON, num_anchors=4)
    _radial(deformable)
    assert _equivariance_error(deformable, batch, feats) < 1e-5


@pytest.mark.xfail(
    strict=True,
    reason="per-cell learned queries and positional embeddings (a fixed body-frame pattern) break the deformable "
    "BEV's yaw equivariance, which the DFT descriptor's rotation invariance needs; fix: radius-only queries "
    "(experiments/results/deformable_review.md, finding 1)",
)
def test_deformable_bev_is_yaw_equivariant(rig):
    batch, feats = rig
    torch.manual_seed(3)
    assert _equivariance_error(DeformableBEVEncoder(**COMMON, num_anchors=4), batch, feats) < 1e-3


def test_radius_query_sharing_makes_the_deformable_bev_yaw_equivariant(rig):
    """The fix of finding 1 as a config choice: with one query / position per ring of cells the BEV rotates with
    the rig (error at float precision, against 0.43 with per-cell tables), at init and after the tables change."""
    batch, feats = rig
    torch.manual_seed(3)
    enc = DeformableBEVEncoder(**COMMON, num_anchors=4, query_sharing="radius")
    q, pos = enc.query_tables()
    assert q.shape == pos.shape == (S * S, C) and enc.query.shape[0] < S * S  # shared rows
    assert _equivariance_error(enc, batch, feats) < 1e-5
    with torch.no_grad():
        enc.query.normal_()  # any values of the shared tables keep the equivariance
        enc.layers[0].cross_attn.sampling_offsets.weight.normal_(std=0.1)
    assert _equivariance_error(enc, batch, feats) < 1e-5
    # the same cells share a row exactly when they lie on the same ring
    c = torch.arange(S) - (S - 1) / 2
    r2 = (c[:, None] ** 2 + c[None, :] ** 2).reshape(-1)
    same_row = enc.query_row[:, None] == enc.query_row[None, :]
    assert torch.equal(same_row, r2[:, None] == r2[None, :])


def test_centred_offset_init_samples_each_anchor_projection_itself(rig):
    """offset_init=centred (finding 2): at init each head's first point lies on the anchor's projection and its
    second where Deformable-DETR's first is (1 px away); with the Deformable-DETR init (default) no point does."""
    batch, feats = rig
    gaps = {}
    for init in ("centred", "detr"):
        torch.manual_seed(4)
        enc = DeformableBEVEncoder(**COMMON, num_anchors=4, num_points=2, offset_init=init)
        with torch.no_grad():
            views = enc._views(batch, (H, W), tuple(feats.shape[-2:]), feats.dtype)
            q, pos = enc.query_tables()
            loc, _ = enc.layers[0].cross_attn.locations_and_weights((q + pos)[views.index], views)
        R, L, heads = loc.shape[:3]
        gap = (loc.view(R, L, heads, 4, 2, 2) - views.ref[:, :, None, :, None, :]).abs().amax(-1)  # (.., A, P)
        gaps[init] = gap[views.anchor_valid[:, :, None, :].expand(R, L, heads, 4)]  # (N, P) unit coordinates
    assert float(gaps["centred"][:, 0].max()) < 1e-6
    assert float(gaps["detr"].min()) > 1.0 / max(feats.shape[-2:]) - 1e-6  # at least one feature pixel away
    torch.testing.assert_close(gaps["centred"][:, 1], gaps["detr"][:, 0])


def test_bad_deformable_knobs_name_the_config_key():
    with pytest.raises(ValueError, match=r"encoder.query_sharing: expected one of \('cell', 'radius'\), got 'ring'"):
        DeformableBEVEncoder(**COMMON, query_sharing="ring")
    with pytest.raises(ValueError, match=r"encoder.offset_init: expected one of \('detr', 'centred'\)"):
        DeformableBEVEncoder(**COMMON, offset_init="zero")


def test_locations_and_weights_equal_the_direct_formulas(rig):
    """loc = ref + offsets / (w, h) and a masked softmax per head: the folded GEMMs and the hand-written softmax
    equal the textbook computation (random projections), and a slot that sees no anchor gets weights 0."""
    batch, feats = rig
    torch.manual_seed(2)
    enc = DeformableBEVEncoder(**COMMON, num_anchors=4, num_points=2).double()
    ca = enc.layers[0].cross_attn
    with torch.no_grad():
        for lin in (ca.sampling_offsets, ca.attention_weights):
            lin.weight.normal_(std=0.5)
            lin.bias.normal_()
        views = enc._views(batch, (H, W), tuple(feats.shape[-2:]), torch.float64)
        views.anchor_valid[0, 0] = False  # one slot that sees nothing
        q_sel = (enc.query + enc.pos)[views.index]
        loc, w = ca.locations_and_weights(q_sel, views)
        R, L = views.index.shape
        A, P, heads = 4, 2, ca.heads
        h, wd = views.feat_hw
        off = ca.sampling_offsets(q_sel).view(R, L, heads, A, P, 2) / torch.tensor([wd, h], dtype=torch.float64)
        loc_ref = views.ref[:, :, None, :, None, :].double() + off
        logits = ca.attention_weights(q_sel).view(R, L, heads, A, P)
        mask = views.anchor_valid[:, :, None, :, None].expand_as(logits)
        w_ref = torch.softmax(logits.masked_fill(~mask, float("-inf")).view(R, L, heads, A * P), -1)
        w_ref = torch.nan_to_num(w_ref, nan=0.0)  # all -inf (the blind slot): 0
    torch.testing.assert_close(loc, loc_ref.view(R, L, heads, A * P, 2))
    torch.testing.assert_close(w, w_ref)
    assert float(w[0, 0].abs().max()) == 0.0
