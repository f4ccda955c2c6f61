"""bevpr.inference.pose: known-answer tests of the BEV warp, the translation / heading estimate and the
composition into a map pose (conventions: body x forward, y left; yaw CCW from map +x; T_map_body)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevpr.inference.pose import (
    PoseConfig,
    compose_map_pose,
    correlation_peak,
    cross_power,
    estimate_relative_pose,
    warp_bev,
)

R_M, X = 32.0, 32  # +-32 m, 2 m cells (the default synthetic BEV)
CELL = 2 * R_M / X


def render(landmarks: np.ndarray, feats: np.ndarray, xy, yaw: float, sigma: float = 2.5) -> torch.Tensor:
    """BEV (C, X, X) of a body at map pose (xy, yaw): each landmark (L, 2) map metres a Gaussian blob of
    its features (L, C), evaluated at the cell centres mapped into the map frame (T_map_body)."""
    c = -R_M + (np.arange(X) + 0.5) * CELL
    bx, by = np.meshgrid(c, c, indexing="ij")  # rows: body x, columns: body y
    cs, sn = math.cos(yaw), math.sin(yaw)
    wx, wy = xy[0] + cs * bx - sn * by, xy[1] + sn * bx + cs * by
    d2 = (wx[..., None] - landmarks[:, 0]) ** 2 + (wy[..., None] - landmarks[:, 1]) ** 2
    return torch.from_numpy(np.einsum("xyl,lc->cxy", np.exp(-d2 / (2 * sigma**2)), feats)).float()


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    return rng.uniform(-70, 70, (400, 2)), rng.normal(size=(400, 6))


def wrap_deg(a):
    return np.abs((np.degrees(a) + 180.0) % 360.0 - 180.0)


def test_warp_moves_a_landmark_to_R_u_plus_t():
    bev = torch.zeros(1, 1, X, X)
    bev[0, 0, 20, 16] = 1.0  # body point u = (x, y) = (8 + 1, 0 + 1) m (cell centres at -31 + 2i)
    out = warp_bev(bev, torch.tensor([math.pi / 2]), torch.tensor([[2.0, -3.0]]))  # +90 deg, then (+2, -3) cells
    i, j = divmod(int(out.flatten().argmax()), X)
    u = np.array([-R_M + (20 + 0.5) * CELL, -R_M + (16 + 0.5) * CELL])
    v = np.array([-u[1], u[0]]) + np.array([2.0, -3.0]) * CELL  # R(90) u + t
    assert (-R_M + (i + 0.5) * CELL, -R_M + (j + 0.5) * CELL) == pytest.approx(tuple(v))


def test_correlation_peak_of_a_circular_sub_cell_shift():
    """A periodic BEV shifted by a fractional number of cells (Fourier shift theorem): the upsampled
    peak finds the shift to a few hundredths of a cell, with height ~1."""
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.avg_pool2d(torch.randn(3, 4, X, X, generator=g), 3, 1, 1, count_include_pad=False)
    true = torch.tensor([[1.3, -2.6], [0.0, 0.45], [-3.71, 2.2]])
    fx = torch.fft.fftfreq(X)[:, None]
    fy = torch.fft.fftfreq(X)[None, :]
    ramp = torch.exp(-2j * math.pi * (fx * true[:, 0, None, None] + fy * true[:, 1, None, None]))  # r(v) = q(v - t)
    r = torch.fft.ifft2(torch.fft.fft2(q) * ramp[:, None]).real
    for whiten in (1.0, 0.5):
        shift, peak, psr = correlation_peak(cross_power(q, r, whiten), upsample=10)
        assert torch.allclose(shift, true, atol=0.05), (whiten, shift)
        assert torch.all(peak > 0.8) and torch.all(psr > 10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relative_pose_and_map_pose_known_answer(scene, seed):
    """Map frame at (p_c, psi_c), query at p_c + d, psi_c + dyaw (any heading, 35% reversed streets
    included): the estimate recovers the query's map pose to a fraction of a 2 m cell and a degree."""
    lm, ft = scene
    rng = np.random.default_rng(seed)
    n = 4
    pc, yc = rng.uniform(-5, 5, (n, 2)), rng.uniform(-math.pi, math.pi, n)
    pq, yq = pc + rng.uniform(-3, 3, (n, 2)), yc + rng.uniform(-math.pi, math.pi, n)
    Q = torch.stack([render(lm, ft, pq[i], yq[i]) for i in range(n)])
    C = torch.stack([render(lm, ft, pc[i], yc[i]) for i in range(n)])
    rel = estimate_relative_pose(Q, C, R_M, 120, PoseConfig(yaw_hypotheses=2, iterations=3, num_rings=40))
    # T_c_q: yaw psi_q - psi_c; translation R(-psi_c)(p_q - p_c)
    t_true = np.stack([np.cos(yc) * (pq - pc)[:, 0] + np.sin(yc) * (pq - pc)[:, 1],
                       -np.sin(yc) * (pq - pc)[:, 0] + np.cos(yc) * (pq - pc)[:, 1]], -1)  # fmt: skip
    assert np.all(wrap_deg(rel.yaw - (yq - yc)) < 1.0)
    assert np.all(np.linalg.norm(rel.translation - t_true, axis=1) < 0.1 * CELL)
    xy, yaw = compose_map_pose(pc, yc, rel.yaw, rel.translation)
    assert np.all(np.linalg.norm(xy - pq, axis=1) < 0.1 * CELL) and np.all(wrap_deg(yaw - yq) < 1.0)
    assert np.all(rel.peak > 0.9)


def test_unrelated_bevs_have_a_low_peak(scene):
    lm, ft = scene
    q = render(lm, ft, (0, 0), 0.0)[None]
    other = render(lm[::-1] * -1.0, np.random.default_rng(5).normal(size=ft.shape), (0, 0), 0.0)[None]
    same = estimate_relative_pose(q, render(lm, ft, (1.0, 0.5), 0.3)[None], R_M, 120)
    diff = estimate_relative_pose(q, other, R_M, 120)
    assert same.peak[0] > 0.9 > 0.5 > diff.peak[0] and same.sharpness[0] > diff.sharpness[0]


def test_compose_map_pose_by_hand():
    xy, yaw = compose_map_pose(
        np.array([[10.0, 5.0]]), np.array([math.pi / 2]), np.array([math.pi]), np.array([[2.0, 1.0]])
    )
    # map frame faces +y: its forward 2 m is map +y, its left 1 m is map -x; heading 90 + 180 -> -90 deg
    np.testing.assert_allclose(xy, [[9.0, 7.0]], atol=1e-12)
    assert yaw[0] == pytest.approx(-math.pi / 2)


def test_fuse_candidates_by_hand():
    from bevpr.inference.pose import fuse_candidates

    x = np.array([[0.0, 1.0, 10.0]])
    y = np.array([[0.0, 0.0, 0.0]])
    yaw = np.array([[math.radians(10), math.radians(20), 0.0]])
    peak = np.array([[0.9, 0.9, 0.95]])
    fx, fy, fyaw = fuse_candidates(x, y, yaw, peak, np.array([0]), radius=2.0, beta=50.0)
    assert fx[0] == pytest.approx(0.5) and fy[0] == 0.0  # the far candidate is out of the radius
    assert math.degrees(fyaw[0]) == pytest.approx(15.0)


def test_translation_gain_recovers_a_known_shrinkage():
    from types import SimpleNamespace

    from bevpr.inference.calibration import fit_translation_gain

    rng = np.random.default_rng(0)
    n = 40
    map_xy, map_yaw = rng.uniform(-50, 50, (n, 2)), rng.uniform(-math.pi, math.pi, n)
    t_true = rng.uniform(-1.5, 1.5, (n, 2))  # query in the map frame's axes
    t_est = t_true * np.array([0.5, 0.25])  # an estimator that shrinks forward by 2, left by 4
    rot = lambda t: np.stack([np.cos(map_yaw) * t[:, 0] - np.sin(map_yaw) * t[:, 1],  # noqa: E731
                              np.sin(map_yaw) * t[:, 0] + np.cos(map_yaw) * t[:, 1]], -1)  # fmt: skip
    est, true = map_xy + rot(t_est), map_xy + rot(t_true)
    res = [
        SimpleNamespace(
            db_indices=np.array([i]), map_rank=0, candidates={"x": est[i : i + 1, 0], "y": est[i : i + 1, 1]}
        )
        for i in range(n)
    ]
    g = fit_translation_gain(res, true, map_xy, map_yaw)
    assert g == pytest.approx((2.0, 4.0), rel=1e-9)


def test_cli_pose_group_takes_its_defaults_from_pose_config():
    """One default: conf/pose/bev.yaml resolves to PoseConfig()'s fields; an override still applies."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from bevpr.localize import pose_config

    conf = str(Path(__file__).resolve().parents[2] / "conf")
    base = ["checkpoint=x", "map.session=db", "query.session=query"]
    with initialize_config_dir(conf, version_base="1.3"):
        cfg = compose("localize", overrides=base)
        moved = compose("localize", overrides=[*base, "pose.fuse_radius_m=0", "pose.whiten=1.0"])
    assert pose_config(cfg.pose) == PoseConfig()
    assert pose_config(moved.pose) == PoseConfig(fuse_radius_m=0.0, whiten=1.0)
    assert pose_config(None) is None


def test_pose_estimation_under_inference_mode_leaves_the_training_path_usable():
    """The polar sampling grid is cached; first built under inference mode (localization), it must still
    serve a later training step's backward (one process running both, as the test suite does)."""
    from bevpr.geometry.polar import _GRID_CACHE, _MATRIX_CACHE, cartesian_to_polar

    R, S = 7, 13  # a grid no other test builds
    _GRID_CACHE.pop((R, S, torch.device("cpu"), torch.float32), None)
    _MATRIX_CACHE.pop((R, S, 16, 16, torch.device("cpu"), torch.float32), None)
    with torch.inference_mode():
        estimate_relative_pose(torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16), 16.0, S, PoseConfig(num_rings=R))
    bev = torch.rand(1, 2, 16, 16, requires_grad=True)
    cartesian_to_polar(bev, R, S).sum().backward()
    assert bev.grad is not None and bev.grad.abs().sum() > 0


def _t_true(pc, yc, pq):
    d = np.asarray(pq, float) - np.asarray(pc, float)
    return np.stack([np.cos(yc) * d[:, 0] + np.sin(yc) * d[:, 1], -np.sin(yc) * d[:, 0] + np.cos(yc) * d[:, 1]], -1)


def test_default_estimator_recovers_sub_cell_offsets(scene):
    """The default PoseConfig (one yaw hypothesis, one iteration) on offsets of a fraction of a 2 m cell,
    the regime of a query next to its map frame: every offset recovered to 0.1 m (1/20 cell), heading to
    0.5 deg, and no shrinkage (the estimate projected on the true offset is on average 0.95-1.05 of it)."""
    lm, ft = scene
    pc = np.zeros((5, 2))
    yc = np.array([0.0, 0.4, -1.2, 2.5, 3.0])
    off = np.array([[0.3, 0.0], [0.0, -0.45], [0.7, -0.5], [-0.35, 0.9], [-0.6, -0.25]])  # metres, map axes
    dyaw = np.radians([0.0, 1.5, -2.0, 3.0, -0.7])
    Q = torch.stack([render(lm, ft, pc[i] + off[i], yc[i] + dyaw[i]) for i in range(5)])
    C = torch.stack([render(lm, ft, pc[i], yc[i]) for i in range(5)])
    rel = estimate_relative_pose(Q, C, R_M, 120)
    t = _t_true(pc, yc, pc + off)
    err = np.linalg.norm(rel.translation - t, axis=1)
    assert np.all(err < 0.1), err
    assert np.all(wrap_deg(rel.yaw - dyaw) < 0.5)
    along = (rel.translation * t).sum(1) / (t**2).sum(1)
    assert abs(along.mean() - 1.0) < 0.05, along


def test_an_image_independent_pattern_pulls_the_shift_towards_zero(scene):
    """A pattern fixed to the BEV grid (the same in query and map frame, as a learned BEV's
    image-independent part) correlates best at zero shift: added to both BEVs it shrinks the estimate
    of a 1.2 m offset to 0.5-0.85 of its length, while the scene alone gives it within 0.1 m. This is the
    mechanism behind the measured shrinkage of the default model (experiments/localization_pose_bias.json)."""
    lm, ft = scene
    off = np.array([[1.2, 0.0], [0.0, 1.2], [-0.85, 0.85]])
    Q = torch.stack([render(lm, ft, off[i], 0.0) for i in range(3)])
    C = torch.stack([render(lm, ft, (0.0, 0.0), 0.0) for _ in range(3)])
    g = torch.Generator().manual_seed(3)
    pattern = torch.nn.functional.avg_pool2d(torch.randn(1, Q.shape[1], X, X, generator=g), 5, 1, 2)
    pattern = pattern * 0.5 * Q.std() / pattern.std()  # ~20% of the energy, as in the default model
    clean = estimate_relative_pose(Q, C, R_M, 120).translation
    biased = estimate_relative_pose(Q + pattern, C + pattern, R_M, 120).translation
    assert np.all(np.linalg.norm(clean - off, axis=1) < 0.1)
    along = (biased * off).sum(1) / (off**2).sum(1)
    assert np.all((along > 0.5) & (along < 0.85)), along
