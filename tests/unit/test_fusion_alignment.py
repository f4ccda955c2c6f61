"""Image and LiDAR polar BEVs share one angular (and radial) convention.

The authors' release has the two grids mirrored and 90 sectors apart (prior-code-notes 1.11). Here one
tall bright pole at a known bearing and range is "seen" by a 4-camera rig and by a LiDAR, both by
analytic ray casting in this file and by the synthetic world's own renderers (``bevpr.data.synthetic``:
default rig, camera and LiDAR ray casting, a red pole on the ground); the image polar BEV comes from the vanilla
encoder's parameter-free sampling step (voxel projection, view averaging) followed by
``cartesian_to_polar``, the LiDAR polar BEV from the polar-pillars scatter step. Both must put the pole
in the same sector, and the LiDAR cell must be the pole's (ring, sector).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bevpr.geometry.polar import cartesian_to_polar, points_to_polar_cells
from bevpr.geometry.transforms import rot_z
from bevpr.models.encoders.vanilla_bev import VanillaBEVEncoder
from bevpr.models.lidar.polar_pillars import PolarPillarsEncoder

R, S = 40, 120
RANGE, Z = 32.0, (0.0, 8.0)
H, W, HFOV = 48, 96, 100.0
CAM_Z, LIDAR_Z = 1.6, 1.9
POLE_RADIUS, POLE_TOP = 0.6, 8.0
R_FRONT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # OpenCV camera looking along body +x


def hit_pole(origin: np.ndarray, dirs: np.ndarray, centre_xy: np.ndarray) -> np.ndarray:
    """Ray length to a vertical cylinder (z in [0, POLE_TOP]) or the ground plane; inf when neither."""
    o, d = origin[None, :2] - centre_xy[None], dirs[:, :2]
    a = (d * d).sum(1)
    b = 2 * (o * d).sum(1)
    c = (o * o).sum(1) - POLE_RADIUS**2
    disc = b * b - 4 * a * c
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-12)), np.inf)
    z = origin[2] + t * dirs[:, 2]
    t_pole = np.where((t > 0) & (z >= 0) & (z <= POLE_TOP), t, np.inf)
    t_ground = np.where(dirs[:, 2] < -1e-6, -origin[2] / np.minimum(dirs[:, 2], -1e-6), np.inf)
    return t_pole, t_ground


def camera_batch(centre_xy: np.ndarray) -> dict:
    """Four pinhole cameras (yaw 0, 90, 180, 270 deg) at (0, 0, CAM_Z); pixels on the pole are 1, else 0."""
    f = (W / 2) / math.tan(math.radians(HFOV) / 2)
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    imgs, Ts = [], []
    for yaw in (0.0, 90.0, 180.0, 270.0):
        T = np.eye(4)
        T[:3, :3] = rot_z(math.radians(yaw)) @ R_FRONT
        T[:3, 3] = [0.0, 0.0, CAM_Z]
        t_pole, t_ground = hit_pole(T[:3, 3], rays @ T[:3, :3].T, centre_xy)
        imgs.append((t_pole < t_ground).astype(np.float32).reshape(H, W))
        Ts.append(T)
    return {
        "images": torch.zeros(1, 4, 3, H, W),
        "intrinsics": torch.tensor(K, dtype=torch.float32).expand(1, 4, 3, 3).clone(),
        "T_body_cam": torch.tensor(np.stack(Ts), dtype=torch.float32)[None],
        "image_valid": torch.ones(1, 4, dtype=torch.bool),
        "features": torch.tensor(np.stack(imgs))[None, :, None],  # (1, V, 1, H, W): the image is the feature
    }


def lidar_points(centre_xy: np.ndarray) -> torch.Tensor:
    """A 32-beam spinning LiDAR at (0, 0, LIDAR_Z): returns on the pole and the ground, body frame."""
    el = np.deg2rad(np.linspace(-25, 15, 32))
    az = np.deg2rad(np.arange(0, 360, 0.25))
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    o = np.array([0.0, 0.0, LIDAR_Z])
    t_pole, t_ground = hit_pole(o, d, centre_xy)
    t = np.minimum(t_pole, t_ground)
    keep = t < 40.0
    pts = o + d[keep] * t[keep, None]
    inten = np.where(t_pole[keep] < t_ground[keep], 0.9, 0.2)
    return torch.tensor(np.concatenate([pts, inten[:, None]], 1), dtype=torch.float32)[None]


def image_polar_bev(batch: dict) -> torch.Tensor:
    """The vanilla encoder's parameter-free step: voxel projection + view mean -> Cartesian -> polar (R, S)."""
    enc = VanillaBEVEncoder(1, 4, bev_range=RANGE, z_range=list(Z), grid_size=64, num_heights=8)
    with torch.no_grad():
        volume = enc.sample_volume(batch["features"], batch)  # (1, 1, Nz, X, Y)
    cart = volume.mean(dim=2)  # (1, 1, X, Y)
    return cartesian_to_polar(cart, R, S)[0, 0]


def lidar_polar_occupancy(points: torch.Tensor) -> torch.Tensor:
    """Points per (ring, sector) above 1 m (the ground excluded), from the polar-pillars scatter step."""
    enc = PolarPillarsEncoder(num_rings=R, num_sectors=S, bev_range=RANGE, z_range=Z, num_heights=8).eval()
    with torch.no_grad():
        cells = enc.scatter(points)  # (1, C, Hz, R, S); last channel log(1 + count)
    count = torch.expm1(cells[0, -1])  # (Hz, R, S)
    return count[1:].sum(0)


@pytest.mark.parametrize("sector,distance", [(37, 20.8), (5, 14.0), (70, 26.0), (101, 9.0)])
def test_pole_lands_in_the_same_polar_cell_for_images_and_lidar(sector, distance):
    bearing = (sector + 0.5) * 2 * math.pi / S
    centre = np.array([distance * math.cos(bearing), distance * math.sin(bearing)])
    img = image_polar_bev(camera_batch(centre))
    occ = lidar_polar_occupancy(lidar_points(centre))

    # LiDAR: the pole's front face, in the pole's own sector
    ring_face = int((distance - POLE_RADIUS) * R / RANGE)
    r_l, s_l = divmod(int(torch.argmax(occ)), S)
    assert s_l == sector, f"LiDAR puts the pole in sector {s_l}, expected {sector}"
    assert r_l in (ring_face, ring_face + 1), f"LiDAR ring {r_l}, expected {ring_face}"

    # images: along the LiDAR cell's ring, the brightest sector is the same; the cell itself is bright
    assert img.max() > 0
    assert int(torch.argmax(img[r_l])) == sector, f"image BEV peaks at sector {int(torch.argmax(img[r_l]))}"
    assert img[r_l, sector] >= 0.5 * img.max()
    # the release's conventions would put it here: mirrored, and mirrored + 90 sectors
    for wrong in (S - 1 - sector, (90 - sector) % S, (sector + 90) % S):
        if abs(wrong - sector) > 2:
            assert img[r_l, wrong] < 0.1 * img[r_l, sector]


def test_marked_cartesian_cell_and_a_lidar_point_share_the_polar_cell():
    X = 64
    step = 2 * RANGE / X
    for i, j in [(40, 50), (10, 33), (20, 5), (55, 12)]:
        x = -RANGE + (i + 0.5) * step  # row i grows with +x (forward)
        y = -RANGE + (j + 0.5) * step  # column j grows with +y (left)
        cart = torch.zeros(1, 1, X, X)
        cart[0, 0, i, j] = 1.0
        polar = cartesian_to_polar(cart, R, S)[0, 0]
        ring_c, sector_c = divmod(int(torch.argmax(polar)), S)
        ring_g, sector_g, inside = points_to_polar_cells(torch.tensor([x, y]), R, S, RANGE)
        occ = lidar_polar_occupancy(torch.tensor([[[x, y, 3.0, 0.5]]]))
        ring_l, sector_l = divmod(int(torch.argmax(occ)), S)
        assert inside and (ring_l, sector_l) == (int(ring_g), int(sector_g))
        # the bilinear polar sampling peaks at (or next to) the cell that contains the marked centre
        assert abs(ring_c - ring_l) <= 1
        assert min((sector_c - sector_l) % S, (sector_l - sector_c) % S) <= 1


def synthetic_pole_views(sector: int, distance: float):
    """The synthetic world's own renderers (camera and LiDAR ray casting, default rig): one red pole on
    the ground plane, body at the map origin with yaw 0. Returns (camera batch with a 'redness' feature,
    body-frame points)."""
    from bevpr.data.synthetic.render import Appearance, Textures, render_camera, render_lidar
    from bevpr.data.synthetic.rigs import build_rig
    from bevpr.data.synthetic.scene import Mat, Scene, make_table
    from bevpr.data.synthetic.textures import GroundMap

    bearing = (sector + 0.5) * 2 * math.pi / S
    centre = [distance * math.cos(bearing), distance * math.sin(bearing)]
    pole = {"cxy": centre, "r": POLE_RADIUS, "z0": 0.0, "z1": POLE_TOP, "mat": Mat.PLAIN,
            "color0": [1.0, 0.0, 0.0], "color1": [1.0, 0.0, 0.0]}  # fmt: skip
    scene = Scene(make_table("boxes", []), make_table("cylinders", [pole]), make_table("ellipsoids", []), ground=True)
    ground = GroundMap(np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint8), -100.0, -100.0, 50.0)
    tex = Textures(None, ground)
    app = Appearance()
    lidar_cfg = {"height": LIDAR_Z, "beams": 32, "vfov_deg": [-25.0, 15.0], "azimuth_resolution_deg": 0.5}
    rig = build_rig("default", (H, W), lidar_cfg)
    feats, Ks, Ts = [], [], []
    for cam in rig.cameras:
        rgb, _ = render_camera(scene, tex, app, cam.K, cam.T_body_cam, (H, W), None)
        rgb = rgb.astype(np.float32) / 255.0
        feats.append(np.clip(rgb[..., 0] - 0.5 * (rgb[..., 1] + rgb[..., 2]), 0.0, None))  # redness
        Ks.append(cam.K)
        Ts.append(cam.T_body_cam)
    V = len(feats)
    batch = {
        "images": torch.zeros(1, V, 3, H, W),
        "intrinsics": torch.tensor(np.stack(Ks), dtype=torch.float32)[None],
        "T_body_cam": torch.tensor(np.stack(Ts), dtype=torch.float32)[None],
        "image_valid": torch.ones(1, V, dtype=torch.bool),
        "features": torch.tensor(np.stack(feats))[None, :, None],
    }
    T_bl = rig.T_body_lidar
    pts = render_lidar(scene, tex, app, T_bl, lidar_cfg, None)  # LiDAR frame; body at the map origin
    pts[:, :3] = pts[:, :3] @ T_bl[:3, :3].T + T_bl[:3, 3]
    return batch, torch.tensor(pts, dtype=torch.float32)[None]


@pytest.mark.parametrize("sector,distance", [(37, 20.8), (88, 15.0)])
def test_synthetic_world_renderers_agree_with_the_lidar_grid(sector, distance):
    batch, points = synthetic_pole_views(sector, distance)
    assert batch["features"].max() > 0.1, "the red pole is visible in the rendered images"
    img = image_polar_bev(batch)
    occ = lidar_polar_occupancy(points)
    r_l, s_l = divmod(int(torch.argmax(occ)), S)
    assert s_l == sector and r_l in (int((distance - POLE_RADIUS) * R / RANGE), int(distance * R / RANGE))
    assert int(torch.argmax(img[r_l])) == sector
    assert img[r_l, sector] >= 0.5 * img.max()
