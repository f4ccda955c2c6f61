"""LiDAR encoders: grid conventions, scatter-max vs a reference loop, yaw equivariance, bad input,
spconv availability and the CPU-training refusal."""

import math

import pytest
import torch

from bevpr.geometry.polar import points_to_polar_cells
from bevpr.models.lidar.cylinder_sparse import CPU_TRAINING_REFUSED, SPCONV_MISSING, spconv_available
from bevpr.models.lidar.cylindrical import cylindrical_point_features, make_grid, scatter_max_cells
from bevpr.models.lidar.polar_pillars import PolarPillarsEncoder

R, S, H, RANGE, Z = 8, 24, 4, 16.0, (0.0, 8.0)
HAS_SPCONV = spconv_available()
needs_spconv = pytest.mark.skipif(
    not HAS_SPCONV, reason="spconv not installed (optional extra `sparse`): cylinder_sparse forward not tested"
)


def polar_cloud(B, P, seed=0, margin=0.1):
    """Points at random cells of the (R, S, H) grid, kept `margin` cell widths away from every cell
    boundary, so rotating by whole sectors never moves a point across a boundary through rounding."""
    g = torch.Generator().manual_seed(seed)
    ring = torch.randint(0, R, (B, P), generator=g)
    sec = torch.randint(0, S, (B, P), generator=g)
    hb = torch.randint(0, H, (B, P), generator=g)

    def frac():
        return margin + (1 - 2 * margin) * torch.rand(B, P, generator=g, dtype=torch.float64)

    rho = (ring + frac()) * RANGE / R
    th = (sec + frac()) * 2 * math.pi / S
    z = Z[0] + (hb + frac()) * (Z[1] - Z[0]) / H
    inten = torch.rand(B, P, generator=g, dtype=torch.float64)
    return rho, th, z, inten


def to_points(rho, th, z, inten, dyaw=0.0):
    th = th + dyaw
    return torch.stack([rho * torch.cos(th), rho * torch.sin(th), z, inten], -1).float()


def pillars(**kw):
    torch.manual_seed(0)
    args = dict(
        num_rings=R,
        num_sectors=S,
        bev_range=RANGE,
        z_range=Z,
        num_heights=H,
        point_channels=(8, 16),
        out_channels=12,
        hidden_channels=8,
        num_blocks=1,
    )
    args.update(kw)
    return PolarPillarsEncoder(**args).eval()


def test_cells_follow_geometry_polar_conventions():
    grid = make_grid(R, S, H, RANGE, Z)
    # a point at bearing 100 deg, radius 9.5 m, z 5 m: sector floor(100 / 15), ring floor(9.5 / 2), height 2
    b = math.radians(100.0)
    pts = torch.tensor([[[9.5 * math.cos(b), 9.5 * math.sin(b), 5.0, 0.3]]])
    feats, cell, mask = cylindrical_point_features(pts, None, grid)
    assert mask.item()
    h, rem = divmod(cell.item(), R * S)
    r, s = divmod(rem, S)
    assert (h, r, s) == (2, 4, 6)
    ring, sector, inside = points_to_polar_cells(pts[..., :2], R, S, RANGE)
    assert (ring.item(), sector.item(), inside.item()) == (r, s, True)
    # counter-clockwise from +x: +y (left) is a quarter turn, S/4 sectors
    _, cell, _ = cylindrical_point_features(torch.tensor([[[0.0, 3.0, 1.0, 0.0]]]), None, grid)
    assert cell.item() % S == S // 4
    # just below +x (bearing -> 2 pi): last sector, no seam column
    _, cell, _ = cylindrical_point_features(torch.tensor([[[5.0, -1e-3, 1.0, 0.0]]]), None, grid)
    assert cell.item() % S == S - 1


def test_out_of_range_and_non_finite_points_are_masked():
    grid = make_grid(R, S, H, RANGE, Z)
    pts = torch.tensor(
        [
            [
                [RANGE + 0.1, 0.0, 1.0, 0.0],
                [1.0, 1.0, Z[1] + 0.1, 0.0],
                [1.0, 1.0, Z[0] - 0.1, 0.0],
                [float("nan"), 1.0, 1.0, 0.0],
                [1.0, float("inf"), 1.0, 0.0],
                [1.0, 1.0, 1.0, float("nan")],
                [1.0, 1.0, 1.0, 0.5],
            ]
        ]
    )
    valid = torch.ones(1, 7, dtype=torch.bool)
    feats, cell, mask = cylindrical_point_features(pts, valid, grid)
    assert mask.tolist() == [[False] * 6 + [True]]
    assert torch.isfinite(feats).all() and (feats[0, :6] == 0).all()
    valid[0, 6] = False
    assert not cylindrical_point_features(pts, valid, grid)[2].any()


def test_scatter_max_equals_reference_loop():
    g = torch.Generator().manual_seed(1)
    B, P, C, N = 2, 40, 3, 7
    values = torch.randn(B, P, C, generator=g)
    cell = torch.randint(0, N, (B, P), generator=g)
    mask = torch.rand(B, P, generator=g) > 0.3
    pooled, count = scatter_max_cells(values, cell, mask, N)
    ref = torch.zeros(B, N, C)
    ref_count = torch.zeros(B, N)
    seen = torch.zeros(B, N, dtype=torch.bool)
    for b in range(B):
        for p in range(P):
            if not mask[b, p]:
                continue
            n = cell[b, p]
            ref[b, n] = values[b, p] if not seen[b, n] else torch.maximum(ref[b, n], values[b, p])
            seen[b, n] = True
            ref_count[b, n] += 1
    torch.testing.assert_close(pooled, ref, rtol=0, atol=0)  # negative maxima kept, empty cells 0
    torch.testing.assert_close(count, ref_count, rtol=0, atol=0)
    assert (pooled[~seen] == 0).all() and (pooled[seen] < 0).any()


def test_scatter_max_gradient_reaches_only_the_max_points():
    values = torch.tensor([[[1.0], [3.0], [2.0]]], requires_grad=True)
    pooled, _ = scatter_max_cells(values, torch.tensor([[0, 0, 1]]), torch.tensor([[True, True, True]]), 2)
    pooled.sum().backward()
    assert values.grad.flatten().tolist() == [0.0, 1.0, 1.0]


@pytest.mark.parametrize("k", [1, 5, S - 3])
def test_pillar_scatter_rolls_exactly_with_yaw(k):
    enc = pillars()
    rho, th, z, i = polar_cloud(2, 300)
    with torch.no_grad():
        a = enc.scatter(to_points(rho, th, z, i))
        b = enc.scatter(to_points(rho, th, z, i, dyaw=k * 2 * math.pi / S))
    assert a.shape == (2, enc.cell_channels, H, R, S)
    assert (a.abs().sum(1) > 0).sum() > 100
    # rotating the cloud by k sectors counter-clockwise moves every cell from s to s + k
    torch.testing.assert_close(b, torch.roll(a, k, dims=-1), rtol=0, atol=2e-5)
    assert not torch.allclose(b, a, atol=1e-3)


def test_pillar_encoder_output_rolls_with_yaw_circular_convs():
    enc = pillars(num_blocks=2)
    rho, th, z, i = polar_cloud(2, 300, seed=3)
    k = 7
    with torch.no_grad():
        a = enc(to_points(rho, th, z, i))
        b = enc(to_points(rho, th, z, i, dyaw=k * 2 * math.pi / S))
    assert a.shape == (2, 12, R, S)
    torch.testing.assert_close(b, torch.roll(a, k, dims=-1), rtol=0, atol=1e-4 * a.abs().max().item())


def test_pillar_encoder_trains_on_cpu_and_handles_bad_input():
    enc = pillars().train()
    rho, th, z, i = polar_cloud(3, 200, seed=5)
    pts = to_points(rho, th, z, i)
    valid = torch.ones(3, 200, dtype=torch.bool)
    pts[0, :10] = float("nan")  # NaN points: masked
    pts[1, 10:20, 2] = float("inf")
    valid[2] = False  # an empty scan (all padding)
    out = enc(pts, valid)
    out.square().mean().backward()
    assert torch.isfinite(out).all()
    assert all(torch.isfinite(p.grad).all() for p in enc.parameters() if p.grad is not None)
    enc.eval()
    with torch.no_grad():
        # NaN/inf points change nothing: same as the cloud without them
        clean = enc(pts[:1, 10:], valid[:1, 10:])
        dirty = enc(pts[:1], valid[:1])
        torch.testing.assert_close(dirty, clean)
        # an empty scan gives the LiDAR BEV of no points: the same for any padding content
        empty = enc(torch.randn(1, 50, 4), torch.zeros(1, 50, dtype=torch.bool))
        empty0 = enc(torch.zeros(1, 0, 4))
        torch.testing.assert_close(empty, empty0)
        assert torch.isfinite(empty).all()


def test_pillar_encoder_rejects_bad_shapes_and_grids():
    enc = pillars()
    with pytest.raises(ValueError, match=r"\(B, P, 4\)"):
        enc(torch.zeros(10, 4))
    with pytest.raises(ValueError, match="z_range"):
        pillars(z_range=(3.0, 1.0))


def test_spconv_missing_message_names_the_fix():
    assert "pip install 'bevpr[sparse]'" in SPCONV_MISSING and "lidar=polar_pillars" in SPCONV_MISSING


@needs_spconv
def test_cylinder_sparse_forward_on_cpu_rolls_with_yaw():
    from bevpr.models.lidar.cylinder_sparse import CylinderSparseEncoder

    torch.manual_seed(0)
    enc = CylinderSparseEncoder(
        num_rings=R, num_sectors=S, bev_range=RANGE, z_range=Z, num_heights=H, channels=(8, 8, 16, 16), out_channels=12
    ).eval()
    rho, th, z, i = polar_cloud(2, 400, seed=2)
    k = 5
    valid = torch.ones(2, 400, dtype=torch.bool)
    valid[1, 200:] = False
    with torch.no_grad():
        a = enc(to_points(rho, th, z, i), valid)
        a2 = enc(to_points(rho, th, z, i), valid)
        b = enc(to_points(rho, th, z, i, dyaw=k * 2 * math.pi / S), valid)
        empty = enc(torch.zeros(2, 5, 4), torch.zeros(2, 5, dtype=torch.bool))
    assert a.shape == (2, 12, R, S) and torch.isfinite(a).all() and torch.isfinite(empty).all()
    torch.testing.assert_close(a2, a, rtol=0, atol=0)  # deterministic (see _single_thread_on_cpu)
    # the seam is circular (duplicated seam voxels), so the whole encoder commutes with sector rolls
    torch.testing.assert_close(b, torch.roll(a, k, dims=-1), rtol=0, atol=1e-4 * a.abs().max().item())


@needs_spconv
def test_cylinder_sparse_refuses_cpu_training_with_a_clear_message():
    from bevpr.models.lidar.cylinder_sparse import CylinderSparseEncoder

    enc = CylinderSparseEncoder(
        num_rings=R, num_sectors=S, bev_range=RANGE, z_range=Z, num_heights=H, channels=(8, 8, 16), out_channels=8
    )
    rho, th, z, i = polar_cloud(1, 50)
    with pytest.raises(RuntimeError, match="cannot be trained on CPU") as err:
        enc.train()(to_points(rho, th, z, i))
    assert str(err.value) == CPU_TRAINING_REFUSED and "lidar=polar_pillars" in str(err.value)
    with torch.no_grad():  # inference in training mode (e.g. a no-grad probe) is fine
        enc(to_points(rho, th, z, i))


def test_cylinder_sparse_without_spconv_raises_import_error(monkeypatch):
    import bevpr.models.lidar.cylinder_sparse as cs

    def fail(name):
        raise ImportError("No module named 'spconv'")

    monkeypatch.setattr(cs.importlib, "import_module", fail)
    assert not cs.spconv_available()
    with pytest.raises(ImportError, match=r"lidar=cylinder_sparse needs spconv"):
        cs.CylinderSparseEncoder(num_rings=R, num_sectors=S, bev_range=RANGE, z_range=Z, num_heights=H)


def test_pillar_compact_scatter_equals_the_dense_reference():
    """The encoder's occupied-only scatter == per-point MLP on every point + dense scatter-max."""
    from bevpr.models.lidar.cylindrical import scatter_mean_cells

    enc = pillars()
    pts = to_points(*polar_cloud(2, 200, seed=7))
    valid = torch.rand(2, 200, generator=torch.Generator().manual_seed(0)) > 0.25
    grid = enc.grid
    with torch.no_grad():
        got = enc.scatter(pts, valid)
        feats, cell, mask = cylindrical_point_features(pts, valid, grid)
        mean, _ = scatter_mean_cells(feats[..., 3:6], cell, mask, grid.num_cells)
        cell_mean = torch.gather(mean, 1, cell.unsqueeze(-1).expand(-1, -1, 3))
        x = enc.point_mlp(torch.cat([feats, feats[..., 3:6] - cell_mean], -1))
        pooled, count = scatter_max_cells(x, cell, mask, grid.num_cells)
        ref = torch.cat([pooled, torch.log1p(count).unsqueeze(-1)], -1)  # (B, N, C + 1)
        ref = ref.permute(0, 2, 1).reshape(2, enc.cell_channels, H, R, S)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)


@needs_spconv
def test_cylinder_sparse_cuda_tensors_with_cpu_only_spconv_name_the_fix():
    from bevpr.models.lidar import cylinder_sparse as cs

    enc = cs.CylinderSparseEncoder(num_rings=R, num_sectors=S, bev_range=RANGE, z_range=Z, num_heights=H).eval()
    enc._cpu_only = True

    class FakeCuda(torch.Tensor):
        @property
        def is_cuda(self):
            return True

    pts = to_points(*polar_cloud(1, 20)).as_subclass(FakeCuda)
    with pytest.raises(RuntimeError, match="pip install spconv-cu120"):
        enc(pts)
