"""Exact properties of the BEV encoders (vanilla voxel projection, deformable cross-attention)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevpr.geometry.camera import project_points
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.geometry.transforms import rot_z
from bevpr.models.encoders.common import pillar_points, rebatch_visible
from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder
from bevpr.models.encoders.vanilla_bev import VanillaBEVEncoder

H, W, F_PX, CAM_Z = 32, 64, 24.0, 1.5
STRIDE = 4
# camera axes (OpenCV x right, y down, z forward) in the body frame of a camera looking along body +x
R_FRONT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def make_rig(yaws_deg, B=1, yaw_offset_deg=0.0, cam_y=0.0, cam_z=CAM_Z):
    """A batch with one pinhole camera per yaw (body frame), all at (0, cam_y, cam_z)."""
    K = torch.tensor([[F_PX, 0.0, (W - 1) / 2], [0.0, F_PX, (H - 1) / 2], [0.0, 0.0, 1.0]])
    Ts = []
    for yaw in yaws_deg:
        T = np.eye(4)
        T[:3, :3] = rot_z(math.radians(yaw + yaw_offset_deg)) @ R_FRONT
        T[:3, 3] = [0.0, cam_y, cam_z]
        Ts.append(T)
    V = len(yaws_deg)
    T = torch.tensor(np.stack(Ts), dtype=torch.float32)
    return {
        "images": torch.zeros(B, V, 3, H, W),
        "intrinsics": K.expand(B, V, 3, 3).clone(),
        "T_body_cam": T.expand(B, V, 4, 4).clone(),
        "image_valid": torch.ones(B, V, dtype=torch.bool),
    }


def select_views(batch, views):
    return {k: v[:, views] for k, v in batch.items()}


def random_features(B, V, C, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, V, C, H // STRIDE, W // STRIDE, generator=g)


def randomize(module, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=g))
    return module.eval()


def vanilla(C=3, grid=16, heights=4, **kw):
    return VanillaBEVEncoder(C, 8, bev_range=16.0, z_range=[0.0, 4.0], grid_size=grid, num_heights=heights, **kw)


def deformable(C=8, grid=16, anchors=4, **kw):
    kw.setdefault("num_heads", 2)
    return DeformableBEVEncoder(C, C, bev_range=16.0, z_range=[0.0, 4.0], grid_size=grid, num_anchors=anchors, **kw)


# ------------------------------------------------------------------------------------------------
def test_rebatch_visible_per_row():
    mask = torch.tensor([[1, 0, 1, 1], [0, 0, 0, 0], [0, 1, 0, 0]], dtype=torch.bool)
    index, keep = rebatch_visible(mask)
    assert index.shape == (3, 3)
    assert keep.tolist() == [[True, True, True], [False, False, False], [True, False, False]]
    assert index[0].tolist() == [0, 2, 3] and index[2, 0].item() == 1


def test_pillar_points_follow_the_bev_convention():
    pts = pillar_points(4, 8.0, [0.0, 2.0], 2)  # cells of 4 m, heights 0.5 and 1.5
    q = 1 * 4 + 3  # row i=1 (x), column j=3 (y)
    assert pts[q, 0].tolist() == [-2.0, 6.0, 0.5]
    assert pts[q, 1, 2].item() == 1.5


def test_vanilla_voxel_reads_its_pinhole_projection():
    """Features encoding their own image coordinates: each voxel reads back (u, v) of its projection."""
    batch = make_rig([0.0])
    enc = vanilla(C=2)
    h, w = H // STRIDE, W // STRIDE
    u_of_col = STRIDE * (torch.arange(w) + 0.5) - 0.5  # image u of feature column centres (resize rule)
    v_of_row = STRIDE * (torch.arange(h) + 0.5) - 0.5
    feats = torch.stack([u_of_col.expand(h, w), v_of_row[:, None].expand(h, w)])[None, None]
    vol = enc.sample_volume(feats, batch)  # (1, 2, Nz, X, Y)
    pts = pillar_points(16, 16.0, [0.0, 4.0], 4).permute(1, 0, 2).reshape(4, 16, 16, 3)
    x, y, z = pts.unbind(-1)
    front = x > 0
    u = (W - 1) / 2 + F_PX * (-y) / x.clamp(min=1e-6)
    v = (H - 1) / 2 + F_PX * (CAM_Z - z) / x.clamp(min=1e-6)
    interior = front & (u > 2) & (u < W - 3) & (v > 2) & (v < H - 3)
    assert interior.sum() > 50
    torch.testing.assert_close(vol[0, 0][interior], u[interior].float(), atol=1e-3, rtol=0)
    torch.testing.assert_close(vol[0, 1][interior], v[interior].float(), atol=1e-3, rtol=0)
    assert torch.all(vol[0][:, ~front] == 0)  # behind the camera: nothing


def test_vanilla_averages_over_the_views_that_see_a_voxel():
    batch = make_rig([0.0, 90.0, 180.0, 270.0])
    enc = vanilla(C=1)
    feats = torch.ones(1, 4, 1, H // STRIDE, W // STRIDE) * torch.tensor([1.0, 2.0, 4.0, 8.0]).view(1, 4, 1, 1, 1)
    vol = enc.sample_volume(feats, batch)[0, 0].reshape(-1)
    _, _, valid = project_points(enc.voxels, batch["intrinsics"], batch["T_body_cam"], (H, W))
    valid = valid[0]  # (V, N)
    weights = torch.tensor([1.0, 2.0, 4.0, 8.0])[:, None]
    # away from the image borders bilinear sampling of a constant map is exact
    uv, _, _ = project_points(enc.voxels, batch["intrinsics"], batch["T_body_cam"], (H, W))
    inner = valid & (uv[0, ..., 0] > STRIDE) & (uv[0, ..., 0] < W - 1 - STRIDE)
    inner &= (uv[0, ..., 1] > STRIDE) & (uv[0, ..., 1] < H - 1 - STRIDE)
    ok = (inner == valid).all(0) & valid.any(0)
    expected = (weights * valid).sum(0) / valid.sum(0).clamp(min=1)
    assert ok.sum() > 100 and (valid.sum(0)[ok] == 2).any()  # some voxels are seen by two views
    torch.testing.assert_close(vol[ok], expected[ok], atol=1e-5, rtol=0)


@pytest.mark.parametrize("turns", [1, 2, 3])
def test_vanilla_sampling_of_yawed_rig_is_a_sector_roll(turns):
    """Rig yawed by 90 deg x turns (T_body_cam left-multiplied by Rz): polar sampling rolls by S/4 x turns."""
    yaws = [0.0, 90.0, 180.0, 270.0]  # four-fold symmetric rig
    enc = vanilla(C=3, grid=24, heights=3)
    feats = random_features(1, 4, 3)
    ref = enc.sample_volume(feats, make_rig(yaws))
    rot = enc.sample_volume(feats, make_rig(yaws, yaw_offset_deg=90.0 * turns))
    R, S = 10, 36
    to_polar = lambda vol: cartesian_to_polar(vol.flatten(1, 2), R, S)  # noqa: E731
    p_ref, p_rot = to_polar(ref), to_polar(rot)
    assert p_ref.abs().sum() > 0
    # a landmark at bearing b now appears at b + 90 deg: rotated[..., s] = reference[..., s - S/4]
    torch.testing.assert_close(p_rot, torch.roll(p_ref, shifts=turns * S // 4, dims=-1), atol=1e-4, rtol=1e-4)
    # the Cartesian volume itself is rotated by 90 deg (rows +x, columns +y, counter-clockwise)
    torch.testing.assert_close(rot, torch.rot90(ref, k=turns, dims=(-2, -1)), atol=1e-4, rtol=1e-4)
    # the same rig with renumbered cameras (the yawed rig maps onto itself) reads the same volume
    perm = [(v - turns) % 4 for v in range(4)]
    renumbered = enc.sample_volume(feats[:, perm], make_rig([yaws[p] for p in perm]))
    torch.testing.assert_close(renumbered, ref, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kind", ["vanilla", "deformable"])
def test_missing_camera_contributes_nothing(kind):
    """image_valid False on camera 2 of sample 0 == the rig without camera 2; sample 1 keeps all four."""
    torch.manual_seed(0)
    yaws = [0.0, 90.0, 180.0, 270.0]
    enc = randomize(vanilla(C=4) if kind == "vanilla" else deformable(C=8))
    C = 4 if kind == "vanilla" else 8
    batch = make_rig(yaws, B=2)
    batch["T_body_cam"][1] = make_rig(yaws, yaw_offset_deg=30.0)["T_body_cam"][0]  # per-sample calibration
    feats = random_features(2, 4, C)
    batch["image_valid"][0, 2] = False
    feats[0, 2] = 1e3  # garbage in the missing view
    with torch.no_grad():
        out = enc(feats, batch)
        three = enc(feats[:1, [0, 1, 3]], select_views(make_rig(yaws), [0, 1, 3]))
        alone = enc(feats[1:], {k: v[1:] for k, v in batch.items()})
    torch.testing.assert_close(out[0:1], three, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out[1:2], alone, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(out[0], out[1], atol=1e-3)


def test_deformable_zero_offsets_read_the_vanilla_projection():
    """Zero offsets and an identity value projection: each anchor's sample = the vanilla voxel feature."""
    C = 4
    enc = deformable(C=C, anchors=4, num_points=2)
    with torch.no_grad():
        for layer in enc.layers:
            layer.cross_attn.sampling_offsets.weight.zero_()
            layer.cross_attn.sampling_offsets.bias.zero_()
        enc.value_proj.weight.copy_(torch.eye(C))
        enc.value_proj.bias.zero_()
    van = vanilla(C=C, heights=4)
    for view in range(4):
        batch = select_views(make_rig([0.0, 90.0, 180.0, 270.0]), [view])
        feats = random_features(1, 1, C, seed=view)
        samples, valid = enc.sample_anchor_features(feats, batch)  # (1,1,Q,heads,A*P,Ch), (1,1,Q,A)
        vol = van.sample_volume(feats, batch)  # (1, C, Nz, X, Y)
        expected = vol[0].flatten(2).permute(2, 1, 0)  # (Q, Nz, C)
        Q, heads, AP, ch = samples.shape[2:]
        got = samples[0, 0].view(Q, heads, 4, 2, ch).permute(0, 2, 3, 1, 4).reshape(Q, 4, 2, C)
        v = valid[0, 0]
        assert v.sum() > 20
        for p in range(2):
            torch.testing.assert_close(got[:, :, p][v], expected[v], atol=1e-5, rtol=1e-5)
        assert torch.all(expected[~v] == 0)


@pytest.mark.parametrize("kind", ["vanilla", "deformable"])
def test_anchors_behind_the_camera_contribute_nothing(kind):
    """A camera at a voxel's height and column: points behind it on its axis would project to the
    principal point if depth were merely clamped; they must be invalid and read nothing."""
    grid, rng = 16, 16.0
    col = 10  # column j: y = -16 + 10.5 * 2 = 5 m
    y_col = -rng + (col + 0.5) * 2 * rng / grid
    z_anchor = 0.5  # the first of 4 heights over [0, 4]
    batch = make_rig([0.0], cam_y=y_col, cam_z=z_anchor)
    pts = pillar_points(grid, rng, [0.0, 4.0], 4)
    behind = pts[:, 0, 0] < 0
    behind_axis = behind & (pts[:, 0, 1] == y_col)
    _, depth, valid = project_points(pts[:, 0].float(), batch["intrinsics"], batch["T_body_cam"], (H, W))
    assert behind_axis.sum() == grid // 2
    # in the camera frame these points are (0, 0, -d): a clamped-depth projection (Simple-BEV, the
    # authors' release) puts them on the principal point, inside the image
    cam = torch.linalg.inv(batch["T_body_cam"][0, 0].double()) @ torch.cat([pts[:, 0], torch.ones(256, 1)], 1).T
    assert cam[:2, behind_axis].abs().max() < 1e-6 and (cam[2, behind_axis] < 0).all()
    assert not valid[0, 0][behind].any() and (depth[0, 0][behind] < 0).all()
    C = 4 if kind == "vanilla" else 8
    feats = torch.ones(1, 1, C, H // STRIDE, W // STRIDE)  # the principal point reads 1 everywhere
    if kind == "vanilla":
        vol = vanilla(C=C).sample_volume(feats, batch)
        assert torch.all(vol[0].flatten(2)[..., behind] == 0) and vol.abs().sum() > 0
        return
    enc = randomize(deformable(C=C, num_layers=1, self_attention=False))
    unseen = dict(batch, image_valid=torch.zeros(1, 1, dtype=torch.bool))
    with torch.no_grad():
        out = enc(feats, batch).flatten(2)[0]  # (C, Q)
        empty = enc(feats, unseen).flatten(2)[0]
    torch.testing.assert_close(out[:, behind], empty[:, behind], atol=1e-6, rtol=0)
    assert not torch.allclose(out[:, ~behind], empty[:, ~behind], atol=1e-3)


def test_deformable_output_shape_gradients_and_batch_independence():
    enc = deformable(C=8)
    batch = make_rig([0.0, 120.0, 240.0], B=2)
    batch["T_body_cam"][1] = make_rig([0.0, 120.0, 240.0], yaw_offset_deg=45.0)["T_body_cam"][0]
    feats = random_features(2, 3, 8).requires_grad_(True)
    out = enc(feats, batch)
    assert out.shape == (2, 8, 16, 16)
    out.square().sum().backward()
    assert feats.grad.abs().sum() > 0
    assert all(p.grad is not None for n, p in enc.named_parameters() if "layers.1" not in n or "norm" not in n)
    with torch.no_grad():
        second = enc(feats[1:].detach(), {k: v[1:] for k, v in batch.items()})
    torch.testing.assert_close(out[1:].detach(), second, atol=1e-5, rtol=1e-5)


def test_deformable_inference_path_equals_the_training_path():
    """Without autograd the layers sample one shared value table and the projected maps are dropped after it is
    built (only their shape is kept): the BEV must equal the one the autograd path (matmul sampling) computes."""
    enc = randomize(deformable(C=8, num_layers=2))
    batch = make_rig([0.0, 90.0, 180.0, 270.0], B=2)
    batch["T_body_cam"][1] = make_rig([0.0, 90.0, 180.0, 270.0], yaw_offset_deg=35.0)["T_body_cam"][0]
    feats = random_features(2, 4, 8, seed=3)
    trained = enc(feats.clone().requires_grad_(True), batch)
    with torch.inference_mode():
        inferred = enc(feats, batch)
    assert trained.requires_grad and not inferred.requires_grad
    torch.testing.assert_close(inferred, trained.detach(), atol=1e-5, rtol=1e-5)
    assert trained.detach().abs().max() > 0.1  # a BEV with content, not two zero maps


def test_rebatching_equals_all_queries_through_all_views():
    enc = randomize(deformable(C=8))
    batch = make_rig([0.0, 90.0, 180.0, 270.0], B=2)
    batch["T_body_cam"][1] = make_rig([0.0, 90.0, 180.0, 270.0], yaw_offset_deg=20.0)["T_body_cam"][0]
    batch["image_valid"][1, 0] = False
    feats = random_features(2, 4, 8)
    with torch.no_grad():
        fast = enc(feats, batch)
        enc.rebatch = False
        naive = enc(feats, batch)
    torch.testing.assert_close(fast, naive, atol=1e-5, rtol=1e-5)


def test_deformable_memory_does_not_hold_a_volume():
    """The rebatched sampling tensors scale with visible queries, never with views x all cells."""
    enc = deformable(C=8, grid=16)
    batch = make_rig([0.0, 90.0, 180.0, 270.0])
    views = enc._views(batch, (H, W), (H // STRIDE, W // STRIDE), torch.float32)
    L = views.index.shape[1]
    assert L < 16 * 16  # each view processes only the queries it sees
    assert views.keep.sum() >= 16 * 16 * 0.9  # ... and together they cover (almost) the whole BEV


def test_bad_inputs_are_refused():
    enc = vanilla()
    with pytest.raises(ValueError, match="B, V, C, h, w"):
        enc(torch.zeros(1, 3, 8, 16), make_rig([0.0]))
    with pytest.raises(ValueError, match="intrinsics"):
        enc(torch.zeros(2, 1, 3, 8, 16), make_rig([0.0]))
