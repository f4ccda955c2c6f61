"""Cheap numerical checks of the deformable BEV encoder (no training): experiments/results/deformable_review.md.

    python experiments/deformable_review.py            # prints the numbers quoted in the review

1. Offset scale: the initial sampling offsets in feature pixels and in degrees of view, on the default rig
   and the tiny backbone's feature map, next to the fault sizes of the robustness studies.
2. Yaw equivariance: the default rig is four-fold symmetric (a 90 deg body yaw permutes the cameras), so
   feeding the views' features permuted by one camera must give the BEV rotated by 90 deg. The vanilla encoder
   does (to float precision); the deformable one does not, because of its per-cell learned queries and
   positional embeddings (a fixed body-frame pattern). The same check with radially symmetric queries
   (a function of the cell's distance from the body only) shows that this alone restores the equivariance.
3. What the residual carries: share of the BEV that does not depend on the images (two unrelated inputs).
4. Offsets' learning rate: the optimizer gives every parameter the same Adam lr; Deformable-DETR uses
   0.1 x lr for sampling_offsets.
"""

from __future__ import annotations

import math

import torch

from bevpr.data import keys
from bevpr.data.synthetic.rigs import build_rig
from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder
from bevpr.models.encoders.vanilla_bev import VanillaBEVEncoder

H, W, STRIDE, C = 96, 192, 8, 32


def rig_batch(batch: int = 1) -> dict:
    rig = build_rig("default", (H, W))
    K = torch.as_tensor(rig.intrinsics(), dtype=torch.float32)
    T = torch.as_tensor(rig.extrinsics(), dtype=torch.float32)
    V = K.shape[0]
    return {
        keys.IMAGES: torch.zeros(batch, V, 3, H, W),
        keys.INTRINSICS: K.expand(batch, V, 3, 3).clone(),
        keys.T_BODY_CAM: T.expand(batch, V, 4, 4).clone(),
    }


def encoders(seed: int = 0, pointwise_vanilla: bool = True):
    """(vanilla, deformable) at their initialisation. ``pointwise_vanilla``: 1x1 height compression and no
    refinement convs (the projection stage alone: a learned 3x3 kernel is not rotation symmetric)."""
    torch.manual_seed(seed)
    common = {"in_channels": C, "out_channels": C, "bev_range": 32.0, "z_range": (0.0, 8.0), "grid_size": 16}
    convs = {"compress_kernel": 1, "num_refine": 0} if pointwise_vanilla else {}
    return VanillaBEVEncoder(**common, num_heights=8, **convs), DeformableBEVEncoder(**common, num_anchors=4)


def radial_symmetrize(enc: DeformableBEVEncoder) -> None:
    """Make the learned queries and positions a function of the cell's distance from the body only (the
    fix proposed in the review): every cell takes the mean embedding of the cells at its radius."""
    S = enc.grid_size
    c = torch.arange(S) - (S - 1) / 2
    r2 = (c[:, None] ** 2 + c[None, :] ** 2).reshape(-1)
    _, ring = torch.unique(r2, return_inverse=True)
    with torch.no_grad():
        for p in (enc.query, enc.pos):
            mean = torch.zeros(int(ring.max()) + 1, p.shape[1]).index_add_(0, ring, p) / torch.bincount(ring)[:, None]
            p.copy_(mean[ring])


def equivariance_error(enc, batch: dict, feats: torch.Tensor) -> float:
    """Relative error between BEV(views shifted by one camera) and the 90-deg-rotated BEV(views); the best
    of the four rotations (the sign convention is then irrelevant)."""
    with torch.no_grad():
        a = enc(feats, batch)
        b = enc(torch.roll(feats, 1, dims=1), batch)
    errs = [float((b - torch.rot90(a, k, dims=(-2, -1))).norm() / a.norm()) for k in range(4)]
    return min(errs)


def main() -> None:
    batch = rig_batch()
    V = batch[keys.IMAGES].shape[1]
    h, w = H // STRIDE, W // STRIDE
    hfov = 2 * math.degrees(math.atan(W / 2 / float(batch[keys.INTRINSICS][0, 0, 0, 0])))
    deg_per_px = hfov / w
    print(
        f"1. offsets: feature map {h}x{w} (stride {STRIDE}), hfov {hfov:.0f} deg -> {deg_per_px:.2f} deg per feature pixel"
    )
    _, d = encoders()
    b = d.layers[0].cross_attn.sampling_offsets.bias.view(d.num_heads, d.num_anchors, d.num_points, 2)
    mags = b.norm(dim=-1)[:, 0, :]
    print(
        f"   initial offsets (feature px) per point: {mags[0].tolist()} -> {[round(m * deg_per_px, 1) for m in mags[0].tolist()]} deg;"
        " the robustness faults are 1-4 deg"
    )
    torch.manual_seed(1)
    feats = torch.randn(1, V, C, h, w)
    van, dfm = encoders()
    van3 = encoders(pointwise_vanilla=False)[0]
    print(
        f"2. yaw equivariance (90 deg = one camera): vanilla projection {equivariance_error(van, batch, feats):.2e} "
        f"(with its 3x3 convs {equivariance_error(van3, batch, feats):.2e}), "
        f"deformable {equivariance_error(dfm, batch, feats):.2e}",
        end="",
    )
    radial_symmetrize(dfm)
    print(f", deformable with radial queries {equivariance_error(dfm, batch, feats):.2e}")
    _, dfm = encoders()
    with torch.no_grad():
        x1 = dfm(torch.randn(1, V, C, h, w), batch).flatten()
        x2 = dfm(torch.randn(1, V, C, h, w), batch).flatten()
        zero = dfm(torch.zeros(1, V, C, h, w), batch).flatten()
    cos = torch.nn.functional.cosine_similarity
    print(
        f"3. residual: cos(BEV(x1), BEV(x2)) for unrelated random inputs = {float(cos(x1, x2, dim=0)):.3f}; "
        f"cos(BEV(x1), BEV(zeros)) = {float(cos(x1, zero, dim=0)):.3f} (the image-free part, LayerNorm(query))"
    )
    # 4. one Adam step at the training lr (1e-3, one group for all parameters) on a random objective: how far do
    # the first layer's sampling offsets move, in feature pixels?
    _, dfm = encoders()
    ca = dfm.layers[0].cross_attn
    opt = torch.optim.Adam(dfm.parameters(), lr=1e-3)
    q_sel = (dfm.query + dfm.pos)[None]  # every cell's layer-0 input (layer 0 offsets depend on nothing else)
    before = ca.sampling_offsets(q_sel).detach()
    out = dfm(torch.randn(2, V, C, h, w), rig_batch(2))
    (out * torch.randn_like(out)).sum().backward()
    opt.step()
    moved = (ca.sampling_offsets(q_sel).detach() - before).abs()
    print(
        f"4. one Adam step (lr 1e-3): layer-0 offsets move by {float(moved.mean()):.3f} feature px on average, "
        f"{float(moved.max()):.3f} at most ({float(moved.mean()) * deg_per_px:.2f} deg); Deformable-DETR uses 0.1 x lr"
    )
    # 5. layer 0's offsets are a function of the learned queries only: the same for every sample and view
    with torch.no_grad():
        a = dfm.layers[0].cross_attn.sampling_offsets(dfm.query + dfm.pos)
    print(
        f"5. layer-0 offsets: one (Q, {a.shape[1]}) table for all inputs (input-independent by construction); "
        f"layer 1 offsets depend on layer 0's image features"
    )


if __name__ == "__main__":
    main()
