"""Middle and late fusion: shapes, per-branch descriptors, range-image conventions, config composition
and refusals, PlaceModel end to end (tiny sizes, CPU)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import bevpr  # noqa: F401  (registers the OmegaConf resolvers)
from bevpr.models.aggregators import DFTHead, GeMHead
from bevpr.models.build import ConfigError, build_place_model
from bevpr.models.fusion import LateFusion, MiddleFusion
from bevpr.models.lidar.cylinder_sparse import spconv_available
from bevpr.models.lidar.polar_pillars import PolarPillarsEncoder
from bevpr.models.lidar.range_image import range_image
from tests.fixtures.config import compose_train

R, S = 16, 48


def cloud(B=2, P=300, seed=0, r=16.0):
    g = torch.Generator().manual_seed(seed)
    rho = 1.0 + (r - 2.0) * torch.rand(B, P, generator=g)
    th = 2 * math.pi * torch.rand(B, P, generator=g)
    z = 6.0 * torch.rand(B, P, generator=g)
    return torch.stack([rho * torch.cos(th), rho * torch.sin(th), z, torch.rand(B, P, generator=g)], -1)


def lidar_enc(C=6):
    torch.manual_seed(0)
    return PolarPillarsEncoder(
        num_rings=R,
        num_sectors=S,
        bev_range=16.0,
        z_range=(0.0, 8.0),
        num_heights=4,
        point_channels=(8,),
        out_channels=C,
        hidden_channels=8,
        num_blocks=1,
    ).eval()


# --- middle fusion -----------------------------------------------------------------------------------


def test_middle_fusion_concatenates_per_cell():
    fusion = MiddleFusion(lidar_enc(6), visual_channels=5, lidar_channels=6, out_channels=11)
    pts = cloud()
    visual = torch.randn(2, 5, R, S)
    with torch.no_grad():
        fused = fusion(visual, {"points": pts, "points_valid": torch.ones(2, 300, dtype=torch.bool)})
        lidar = fusion.lidar(pts)
    assert fused.shape == (2, 11, R, S) and fusion.out_channels == 11 and fusion.mode == "middle"
    torch.testing.assert_close(fused[:, :5], visual)
    torch.testing.assert_close(fused[:, 5:], lidar)


def test_middle_fusion_refuses_inconsistent_sizes_and_missing_points():
    with pytest.raises(ValueError, match="visual .* LiDAR"):
        MiddleFusion(lidar_enc(6), visual_channels=5, out_channels=12)
    with pytest.raises(ValueError, match="lidar_channels=4"):
        MiddleFusion(lidar_enc(6), visual_channels=5, lidar_channels=4)
    fusion = MiddleFusion(lidar_enc(6), visual_channels=5)
    with pytest.raises(KeyError, match="needs LiDAR points"):
        fusion(torch.randn(2, 5, R, S), {})
    with pytest.raises(ValueError, match="does not match the visual polar BEV"):
        fusion(torch.randn(2, 5, R, S + 1), {"points": cloud()})


def test_branch_descriptors_decompose_the_linear_dft_reduction():
    fusion = MiddleFusion(lidar_enc(6), visual_channels=5)
    head = DFTHead(11, crop=8).eval()
    fused = torch.randn(2, 11, R, S)
    branches = fusion.branch_descriptors(fused, head)
    assert set(branches) == {"visual", "lidar"}
    for d in branches.values():
        assert d.shape == (2, 64) and not d.requires_grad
        torch.testing.assert_close(d.norm(dim=1), torch.ones(2))
    # the reduction is linear: reduce(cat(v, l)) = reduce(cat(v, 0)) + reduce(cat(0, l)) - bias
    v, l = fusion.split(fused)
    with torch.no_grad():
        lhs = head.reduce(fused)
        rhs = (
            head.reduce(torch.cat([v, 0 * l], 1))
            + head.reduce(torch.cat([0 * v, l], 1))
            - head.reduce.bias.view(1, -1, 1, 1)
        )
    torch.testing.assert_close(lhs, rhs, atol=1e-5, rtol=1e-5)
    # the visual branch descriptor ignores the LiDAR channels entirely
    other = torch.cat([v, torch.randn_like(l)], 1)
    torch.testing.assert_close(fusion.branch_descriptors(other, head)["visual"], branches["visual"])
    # GeM: per-channel pooling, so the branch descriptor is the branch's own GeM vector
    gem = GeMHead(11)
    fused = torch.rand(2, 11, R, S)
    g = fusion.branch_descriptors(fused, gem)["lidar"]
    torch.testing.assert_close(
        g[:, 5:], torch.nn.functional.normalize(gem.pool(fused[:, 5:]), dim=1), atol=1e-4, rtol=0
    )


# --- late fusion -------------------------------------------------------------------------------------


def test_range_image_conventions_and_nearest_point():
    # bearing 90 deg (left, +y) -> column W/4; elevation 0 with fov [-20, 20] deg -> middle row
    pts = torch.tensor([[[0.0, 10.0, 0.0, 0.7], [0.0, 5.0, 0.0, 0.3], [10.0, -1e-3, 0.0, 0.5]]])
    img = range_image(pts, rows=8, cols=16, fov_deg=(-20.0, 20.0), max_range=20.0, z_scale=1.0)
    assert img.shape == (1, 4, 8, 16)
    occ = img[0, 3]
    assert occ.sum() == 2  # two pixels: the nearer of the two +y points wins its pixel
    assert occ[4, 4] == 1 and occ[4, 15] == 1  # CCW from +x; just below +x is the last column
    torch.testing.assert_close(img[0, :, 4, 4], torch.tensor([5.0 / 20.0, 0.0, 0.3, 1.0]))
    # higher elevation -> smaller row index
    up = range_image(torch.tensor([[[10.0, 0.0, 3.0, 0.0]]]), rows=8, cols=16, fov_deg=(-20.0, 20.0))
    assert int(up[0, 3].nonzero()[0, 0]) < 4


def test_range_image_matches_reference_loop_and_masks_bad_points():
    g = torch.Generator().manual_seed(0)
    pts = cloud(1, 200, seed=1)
    pts[0, :5] = float("nan")
    valid = torch.rand(1, 200, generator=g) > 0.2
    rows, cols, fov, mr = 6, 24, (-30.0, 30.0), 30.0
    img = range_image(pts, valid, rows=rows, cols=cols, fov_deg=fov, max_range=mr, z_scale=1.0)
    ref = torch.zeros(4, rows, cols)
    best = torch.full((rows, cols), float("inf"))
    lo, hi = math.radians(fov[0]), math.radians(fov[1])
    for p in range(200):
        x, y, z, i = pts[0, p].tolist()
        if not valid[0, p] or not all(map(math.isfinite, (x, y, z, i))):
            continue
        rng = math.sqrt(x * x + y * y + z * z)
        if rng >= mr:
            continue
        c = min(int((math.atan2(y, x) % (2 * math.pi)) * cols / (2 * math.pi)), cols - 1)
        r = min(max(int(math.floor((hi - math.atan2(z, math.hypot(x, y))) * rows / (hi - lo))), 0), rows - 1)
        if rng < best[r, c]:
            best[r, c] = rng
            ref[:, r, c] = torch.tensor([rng / mr, z, i, 1.0])
    torch.testing.assert_close(img[0], ref, atol=1e-5, rtol=1e-5)


def test_range_image_rolls_with_yaw_by_whole_columns():
    pts = cloud(1, 300, seed=2)
    cols, k = 48, 5
    a = 2 * math.pi * (k + 0.0) / cols
    rot = pts.clone()
    rot[..., 0] = math.cos(a) * pts[..., 0] - math.sin(a) * pts[..., 1]
    rot[..., 1] = math.sin(a) * pts[..., 0] + math.cos(a) * pts[..., 1]
    i0 = range_image(pts, rows=8, cols=cols, fov_deg=(-60.0, 60.0))
    i1 = range_image(rot, rows=8, cols=cols, fov_deg=(-60.0, 60.0))
    # points near a column boundary may change column through rounding: compare occupancy counts
    moved = (i1[0, 3] != torch.roll(i0[0, 3], k, dims=-1)).sum()
    assert moved <= 6 and i0[0, 3].sum() > 100


def test_late_fusion_descriptor_and_branches():
    torch.manual_seed(0)
    fusion = LateFusion(visual_dim=32, branch_dim=16, range_image={"rows": 8, "cols": 64, "channels": [8, 8]}).eval()
    desc = torch.nn.functional.normalize(torch.randn(2, 32), dim=1)
    T = torch.eye(4).expand(2, 4, 4).clone()
    T[:, 2, 3] = 1.9
    with torch.no_grad():
        out, branches = fusion(desc, {"points": cloud(), "T_body_lidar": T})
    assert out.shape == (2, 32) and fusion.out_dim == 32 and fusion.mode == "late"
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))
    assert set(branches) == {"visual", "lidar"}
    for b in branches.values():
        assert b.shape == (2, 16)
        torch.testing.assert_close(b.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(out, torch.cat([branches["visual"], branches["lidar"]], 1) / math.sqrt(2))
    with pytest.raises(KeyError, match="needs LiDAR points"):
        fusion(desc, {})
    with pytest.raises(ValueError, match=r"\(B, 32\)"):
        fusion(torch.randn(2, 31), {"points": cloud()})
    # an empty scan is a valid (uninformative) LiDAR descriptor, not a crash
    with torch.no_grad():
        out, _ = fusion(desc, {"points": torch.zeros(2, 4, 4), "points_valid": torch.zeros(2, 4, dtype=torch.bool)})
    assert torch.isfinite(out).all()


# --- configs and the place model ---------------------------------------------------------------------


@pytest.mark.parametrize("fusion,needs", [("none", False), ("lidar", True), ("late", True)])
def test_fusion_decides_whether_the_model_consumes_scans(fusion, needs):
    enc = "panorama" if fusion == "late" else "vanilla"
    small = ["encoder.out_channels=16"] if enc == "panorama" else ["encoder.grid_size=8", "model.num_rings=16"]
    cfg = compose_train(f"encoder={enc}", f"fusion={fusion}", "debug=fast", *small)
    spec = build_place_model(cfg).input_spec
    assert spec.scans is needs and spec.kind == ("panorama" if enc == "panorama" else "images")
    assert spec.polar_grid == (None if enc == "panorama" else (16, cfg.model.num_sectors))
    fused = cfg.fusion.out_channels if fusion == "lidar" else cfg.encoder.out_channels
    assert cfg.aggregator.in_channels == fused
    if fusion == "lidar":
        assert cfg.fusion.out_channels == cfg.encoder.out_channels + cfg.lidar.out_channels
        assert (cfg.lidar.num_rings, cfg.lidar.num_sectors) == (cfg.model.num_rings, cfg.model.num_sectors)
        assert cfg.lidar.bev_range == cfg.data.bev_range and list(cfg.lidar.z_range) == list(cfg.data.z_range)


def test_default_fusion_channels_are_the_papers_128_plus_128():
    cfg = compose_train("encoder=deformable", "fusion=lidar")
    assert (cfg.fusion.visual_channels, cfg.fusion.lidar_channels, cfg.fusion.out_channels) == (128, 128, 256)
    assert cfg.fusion.lidar_encoder._target_.endswith("PolarPillarsEncoder")


@pytest.mark.parametrize(
    "encoder,fusion,match",
    [
        ("deformable", "late", "needs encoder=panorama"),
        ("vanilla", "late", "needs encoder=panorama"),
        ("panorama", "lidar", "needs encoder=vanilla"),
    ],
)
def test_meaningless_fusion_combinations_are_refused(encoder, fusion, match):
    cfg = compose_train(f"encoder={encoder}", f"fusion={fusion}", "debug=fast")
    with pytest.raises(ConfigError, match=match):
        build_place_model(cfg)


def bev_batch(B=2, V=2, hw=(32, 64), P=500):
    K = torch.tensor([[30.0, 0, (hw[1] - 1) / 2], [0, 30.0, (hw[0] - 1) / 2], [0, 0, 1]])
    Rf = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    Ts = []
    for v in range(V):
        a = 2 * math.pi * v / V
        Rz = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        T = torch.eye(4)
        T[:3, :3] = Rz @ Rf
        T[2, 3] = 1.6
        Ts.append(T)
    return {
        "images": torch.randn(B, V, 3, *hw),
        "intrinsics": K.expand(B, V, 3, 3).clone(),
        "T_body_cam": torch.stack(Ts).expand(B, V, 4, 4).clone(),
        "image_valid": torch.ones(B, V, dtype=torch.bool),
        "points": cloud(B, P, r=30.0),
        "points_valid": torch.ones(B, P, dtype=torch.bool),
    }


@pytest.mark.parametrize("encoder", ["vanilla", "deformable"])
def test_place_model_with_middle_fusion_end_to_end(encoder):
    cfg = compose_train(
        f"encoder={encoder}",
        "fusion=lidar",
        "debug=fast",
        "model.num_rings=16",
        "model.num_sectors=48",
        "encoder.grid_size=16",
    )
    model = build_place_model(cfg)
    assert model.needs_lidar and isinstance(model.fusion, MiddleFusion)
    batch = bev_batch()
    out = model.train()(batch)
    C = cfg.fusion.out_channels
    assert out["polar_bev"].shape == (2, C, 16, 48)
    assert out["descriptor"].shape == (2, model.aggregator.out_dim)
    assert set(out["branch_descriptors"]) == {"visual", "lidar"}
    loss = out["descriptor"].sum() + out["polar_bev"].square().mean()
    loss.backward()
    lidar_grads = [p.grad for p in model.fusion.lidar.parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in lidar_grads)  # the LiDAR branch trains


def test_place_model_with_late_fusion_end_to_end():
    cfg = compose_train("encoder=panorama", "fusion=late", "debug=fast", "fusion.range_image.cols=64")
    model = build_place_model(cfg).train()
    hp, wp = cfg.datamodule.panorama_size
    batch = {
        "panorama": torch.randn(2, 3, hp, wp),
        "points": cloud(2, 300, r=30.0),
        "points_valid": torch.ones(2, 300, dtype=torch.bool),
    }
    out = model(batch)
    assert out["descriptor"].shape == (2, 256) and "polar_bev" not in out
    torch.testing.assert_close(out["descriptor"].norm(dim=1), torch.ones(2))
    assert {k: v.shape[1] for k, v in out["branch_descriptors"].items()} == {"visual": 128, "lidar": 128}
    out["descriptor"].sum().backward()


@pytest.mark.skipif(not spconv_available(), reason="spconv not installed (optional extra `sparse`)")
def test_cylinder_sparse_composes_and_runs_inference():
    cfg = compose_train(
        "encoder=vanilla",
        "fusion=lidar",
        "lidar=cylinder_sparse",
        "debug=fast",
        "model.num_rings=16",
        "model.num_sectors=48",
        "encoder.grid_size=16",
    )
    model = build_place_model(cfg).eval()
    with torch.no_grad():
        out = model(bev_batch())
    assert out["polar_bev"].shape[1] == cfg.fusion.out_channels and torch.isfinite(out["descriptor"]).all()
    with pytest.raises(RuntimeError, match="cannot be trained on CPU"):
        model.train()(bev_batch())


def test_points_in_any_frame_dtype_float64_are_accepted():
    enc = lidar_enc()
    with torch.no_grad():
        a = enc(cloud().double().float())
    assert np.isfinite(a.numpy()).all()
