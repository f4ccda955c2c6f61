"""Rendering geometry of the synthetic world: pixels and LiDAR ranges agree with the projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevpr.data.synthetic.faults import perturbed_extrinsics
from bevpr.data.synthetic.render import Appearance, Textures, lidar_directions, render_camera, render_lidar
from bevpr.data.synthetic.rigs import PRESETS, build_rig
from bevpr.data.synthetic.scene import Mat, Scene, Table, make_table
from bevpr.data.synthetic.textures import GroundMap, make_facade_atlas
from bevpr.geometry.camera import project_points

H, W = 48, 96


def _textures() -> Textures:
    atlas = make_facade_atlas(2, np.random.default_rng(0))
    ground = GroundMap(cls=np.zeros((4, 4), np.uint8), noise=np.zeros((4, 4), np.uint8), x0=-1, y0=-1, res=0.5)
    return Textures(atlas, ground)


def _box_scene(lo, hi) -> Scene:
    boxes = make_table("boxes", [{"lo": lo, "hi": hi, "mat": Mat.PLAIN, "color0": (0.8, 0.2, 0.2)}])
    return Scene(boxes, Table("cylinders"), Table("ellipsoids"), ground=False)


def _silhouette(scene: Scene, K: np.ndarray, T_map_cam: np.ndarray) -> np.ndarray:
    _, depth = render_camera(scene, _textures(), Appearance(noise_sigma=0.0), K, T_map_cam, (H, W), rng=None)
    return np.isfinite(depth)


def _project(corner, K, T_body_cam) -> np.ndarray:
    uv, depth, valid = project_points(
        torch.tensor([corner], dtype=torch.float64),
        torch.tensor(K, dtype=torch.float64)[None, None],
        torch.tensor(T_body_cam, dtype=torch.float64)[None, None],
        (H, W),
    )
    assert bool(valid[0, 0, 0])
    return uv[0, 0, 0].numpy()


def _first_inside(mask: np.ndarray) -> tuple[int, int]:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(cols[0])


def test_box_corner_lands_on_projected_pixel():
    rig = build_rig("default", (H, W))
    cam = rig.cameras[0]  # front, looking along body +x; body frame = map frame here
    corner = (9.0, 1.3, 2.9)  # top-left corner of the box face seen by the camera (+y is image left)
    scene = _box_scene((9.0, -1.0, 0.9), (11.0, 1.3, 2.9))
    mask = _silhouette(scene, cam.K, cam.T_body_cam)
    u, v = _project(corner, cam.K, cam.T_body_cam)
    top, left = _first_inside(mask)
    # pixel centres are integers: the first pixel inside the silhouette is the first centre >= the edge
    assert left == math.ceil(u - 1e-6) and top == math.ceil(v - 1e-6), (u, v, left, top)
    assert mask[top, left] and not mask[top - 1, left] and not mask[top, left - 1]
    assert mask.sum() > 50


def test_rig_yaw_symmetry_left_camera_sees_box_on_the_left():
    rig = build_rig("default", (H, W))
    left_cam = rig.cameras[1]
    # the box rotated by +90 deg about z: same image in the left camera as the front one sees above
    scene = _box_scene((-1.3, 9.0, 0.9), (1.0, 11.0, 2.9))
    front = _silhouette(_box_scene((9.0, -1.0, 0.9), (11.0, 1.3, 2.9)), rig.cameras[0].K, rig.cameras[0].T_body_cam)
    left = _silhouette(scene, left_cam.K, left_cam.T_body_cam)
    assert np.array_equal(front, left)


def test_injected_extrinsic_error_moves_pixel_as_projection_predicts():
    rig = build_rig("default", (H, W))
    cam = rig.cameras[0]
    T_nom = rig.extrinsics().astype(np.float64)
    T_bad = perturbed_extrinsics(T_nom, {"rot_sigma_deg": 4.0, "trans_sigma_m": 0.05, "seed": 3})
    assert not np.allclose(T_bad[0], T_nom[0])
    corner = (9.0, 1.3, 2.9)
    scene = _box_scene((9.0, -1.0, 0.9), (11.0, 1.3, 2.9))
    uv_nom = _project(corner, cam.K, T_nom[0])
    uv_bad = _project(corner, cam.K, T_bad[0])
    shift = np.linalg.norm(uv_bad - uv_nom)
    assert shift > 1.5, shift
    # The silhouette's corner follows the perturbed projection (rotation tilts edges: check a window).
    mask = _silhouette(scene, cam.K, T_bad[0])
    ys, xs = np.nonzero(mask)
    d = np.hypot(xs - uv_bad[0], ys - uv_bad[1])
    d_nom = np.hypot(xs - uv_nom[0], ys - uv_nom[1])
    assert d.min() < 1.5 and d_nom.min() > d.min() + 0.5


def test_lidar_beam_hits_wall_at_known_distance():
    wall = _box_scene((10.0, -20.0, -10.0), (10.5, 20.0, 10.0))  # no ground: the wall extends below z = 0
    cfg = {
        "beams": 3,
        "vfov_deg": [-10.0, 10.0],
        "azimuth_resolution_deg": 1.0,
        "max_range": 60.0,
        "min_range": 0.5,
        "range_noise": 0.0,
        "height": 1.9,
    }
    T = np.eye(4)
    T[2, 3] = 1.9
    pts = render_lidar(wall, _textures(), Appearance(), T, cfg, rng=None)
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    ahead = pts[(np.abs(pts[:, 1]) < 1e-4) & (np.abs(pts[:, 2]) < 1e-4)]  # azimuth 0, elevation 0
    assert len(ahead) == 1
    assert ahead[0, 0] == pytest.approx(10.0, abs=1e-4)
    # every return lies on the wall plane x = 10 (LiDAR frame = map frame shifted by 1.9 m in z)
    assert np.allclose(pts[:, 0], 10.0, atol=1e-3)
    assert 0 < pts[:, 3].min() and pts[:, 3].max() <= 1
    # 1 deg azimuth, 3 beams: the wall (+-63 deg seen from 10 m) yields 3 x 127 returns
    assert len(pts) == 3 * 127


def test_lidar_range_noise_and_directions():
    d = lidar_directions({"beams": 32, "vfov_deg": [-25, 15], "azimuth_resolution_deg": 1.0})
    assert d.shape == (32 * 360, 3)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    el = np.rad2deg(np.arcsin(d[:, 2]))
    assert el.min() == pytest.approx(-25, abs=1e-4) and el.max() == pytest.approx(15, abs=1e-4)
    wall = _box_scene((10.0, -20.0, 0.0), (10.5, 20.0, 10.0))
    cfg = {"beams": 1, "vfov_deg": [0.0, 0.0], "azimuth_resolution_deg": 0.25, "range_noise": 0.05}
    pts = render_lidar(wall, _textures(), Appearance(), np.eye(4), cfg, rng=np.random.default_rng(0))
    r = np.linalg.norm(pts[:, :3], axis=1)
    true = 10.0 / np.abs(pts[:, 0] / r)
    assert 0.03 < np.std(r - true) < 0.07


def test_rig_presets_and_errors():
    for name in PRESETS:
        rig = build_rig(name, (96, 192))
        assert len(rig.cameras) == {"default": 4, "nclt_like": 5, "oxford_like": 4}[name]
        for c in rig.cameras:
            assert c.width == 192 and c.height == 96
            assert c.T_body_cam[2, 3] > 1.0  # above the ground (body origin on the ground)
    hfov = 2 * np.degrees(np.arctan(96 / build_rig("default", (96, 192)).cameras[0].K[0, 0]))
    assert hfov == pytest.approx(100.0)
    with pytest.raises(ValueError, match="default.*nclt_like.*oxford_like"):
        build_rig("fisheye9", (96, 192))
    # the default rig is four-fold symmetric: rotating the body by 90 deg permutes the cameras
    rig = build_rig("default", (96, 192))
    Rz = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    T = rig.extrinsics().astype(np.float64)
    for k in range(4):
        assert np.allclose(Rz @ T[k], T[(k + 1) % 4], atol=1e-6)
