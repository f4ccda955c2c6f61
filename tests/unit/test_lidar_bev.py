"""The LiDAR pose BEV (bevpr.inference.lidar_bev): cell conventions, what is left out, and the pose it gives."""

import math

import numpy as np
import pytest
import torch

from bevpr.errors import ConfigError
from bevpr.inference.lidar_bev import lidar_bev
from bevpr.inference.pose import PoseConfig, estimate_relative_pose

R_M = 32.0


def test_cells_follow_the_bev_convention_and_ground_invalid_and_far_points_are_left_out():
    """Row i grows with +x, column j with +y, cells of 2 r / X over [-r, r] (docs/design.md)."""
    pts = torch.tensor(
        [
            [10.3, -5.1, 2.0, 0.0],  # -> cell (21, 13) at 2 m cells
            [10.9, -4.2, 3.5, 0.0],  # same cell, higher
            [10.5, -5.0, 0.1, 0.0],  # ground: left out
            [-31.9, 31.9, 1.0, 0.0],  # corner cell (0, 31)
            [40.0, 0.0, 1.0, 0.0],  # outside the square
            [float("nan"), 0.0, 1.0, 0.0],  # not finite
            [0.5, 0.5, 1.0, 0.0],  # padding (invalid)
        ]
    )[None]
    valid = torch.tensor([[True] * 6 + [False]])
    bev = lidar_bev(pts, valid, R_M, 32, blur_cells=0.0)
    assert bev.shape == (1, 2, 32, 32) and bev.dtype == torch.float32
    count = torch.expm1(bev[0, 0])
    assert count[21, 13] == pytest.approx(2.0) and bev[0, 1, 21, 13] == pytest.approx(3.5)
    assert count[0, 31] == pytest.approx(1.0) and bev[0, 1, 0, 31] == pytest.approx(1.0)
    assert count.sum() == pytest.approx(3.0)  # nothing else landed anywhere
    assert bev[0, 1, 16, 16] == 0.0  # the padded point
    blurred = lidar_bev(pts, valid, R_M, 32)  # the default blur spreads each cell, keeping its mass
    assert float(blurred[0, 0, 16:27, 8:19].sum()) == pytest.approx(float(bev[0, 0, 21, 13]), rel=1e-5)
    assert blurred[0, 0, 21, 13] < bev[0, 0, 21, 13] and blurred[0, 0, 22, 13] > 0


def test_bad_input_is_refused_with_the_shape():
    with pytest.raises(ValueError, match=r"lidar_bev: points must be \(B, P, >= 3\).*\(5, 4\)"):
        lidar_bev(torch.zeros(5, 4), None, R_M, 32)
    with pytest.raises(ValueError, match="grid_size > 0"):
        lidar_bev(torch.zeros(1, 5, 4), None, R_M, 0)
    with pytest.raises(ConfigError, match=r"pose.bev_source: expected one of \['image', 'lidar'\], got 'radar'"):
        PoseConfig(bev_source="radar")


def _scene(rng: np.random.Generator) -> np.ndarray:
    """World points (N, 3): 40 poles and 12 wall segments, sampled densely from 0.3 to 4 m high."""
    poles = rng.uniform(-28, 28, (40, 2))
    pts = [np.column_stack([np.repeat(poles, 12, 0), np.tile(np.linspace(0.3, 4.0, 12), 40)])]
    for _ in range(12):
        a, b = rng.uniform(-26, 26, 2), rng.uniform(-26, 26, 2)
        s = np.linspace(0, 1, 120)[:, None]
        xy = a + s * (b - a)
        h = rng.uniform(1.5, 6.0)
        pts.append(np.column_stack([np.repeat(xy, 4, 0), np.tile(np.linspace(0.3, h, 4), 120)]))
    return np.concatenate(pts)


@pytest.mark.parametrize("grid", [64, 128])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_rasters_of_two_poses_give_their_relative_pose(seed, grid):
    """One scene seen from the map frame (origin) and from a query moved by up to 1.5 m and 8 degrees: the
    estimate on the LiDAR rasters recovers T_c_q to 0.15 m, a fraction of the 1 m / 0.5 m cell."""
    rng = np.random.default_rng(seed)
    world = _scene(rng)
    t = rng.uniform(-1.5, 1.5, 2)
    d = math.radians(rng.uniform(-8, 8))
    c, s = math.cos(d), math.sin(d)
    rel = world[:, :2] - t
    q_xy = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])  # R(-d)(w - t)

    def as_scan(xy):
        return torch.tensor(np.column_stack([xy, world[:, 2], np.zeros(len(xy))]), dtype=torch.float32)

    Q = lidar_bev(as_scan(q_xy)[None], None, R_M, grid)
    C = lidar_bev(as_scan(world[:, :2])[None], None, R_M, grid)
    est = estimate_relative_pose(Q, C, R_M, 120, PoseConfig(iterations=2, fuse_radius_m=0.0))
    assert abs(math.degrees(est.yaw[0] - d)) < 0.5, (math.degrees(est.yaw[0]), math.degrees(d))
    assert np.linalg.norm(est.translation[0] - t) < 0.15, (est.translation[0], t)
