"""Training-time rig augmentation (bevpr.data.rig_augment): the warped image agrees with the new calibration,
calibration noise leaves the image alone, dropout keeps a camera, off means nothing drawn."""

import math

import numpy as np
import pytest
import torch

from bevpr.data import keys
from bevpr.data.datamodule import PlaceDataModule
from bevpr.data.rig_augment import RigAugment
from bevpr.errors import ConfigError
from bevpr.geometry.camera import project_points
from bevpr.geometry.transforms import make_se3, matrix_to_euler, rot_z
from tests.fixtures.place_world import data_config

H, W = 96, 160
K = np.array([[90.0, 0.0, 79.5], [0.0, 90.0, 47.5], [0.0, 0.0, 1.0]])
# camera looking along body +x (camera z forward = body x, camera x right = body -y, camera y down = body -z)
R_BODY_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rig(V=2):
    Ts = np.stack([make_se3(rot_z(v * math.pi / 2) @ R_BODY_CAM, [0.3 * v, 0.1, 1.5]) for v in range(V)])
    return np.repeat(K[None], V, 0), Ts


def _project(p_body, Ks, Ts):
    uv, _, valid = project_points(
        torch.as_tensor(p_body, dtype=torch.float64),
        torch.as_tensor(Ks, dtype=torch.float64)[None],
        torch.as_tensor(Ts, dtype=torch.float64)[None],
        (H, W),
    )
    return uv[0].numpy(), valid[0].numpy()


def _blob_image(u, v, sigma=2.0):
    """A Gaussian blob at (u, v) on the border-fill colour (the ImageNet mean), so that fill adds no weight."""
    yy, xx = np.mgrid[0:H, 0:W]
    g = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2)).astype(np.float32)
    return np.array([0.485, 0.456, 0.406], np.float32) + 0.5 * g[..., None]


def _centroid(img, u, v, r=9):
    y0, x0 = int(round(v)) - r, int(round(u)) - r
    w = img[y0 : y0 + 2 * r + 1, x0 : x0 + 2 * r + 1, 0] - 0.485
    yy, xx = np.mgrid[y0 : y0 + 2 * r + 1, x0 : x0 + 2 * r + 1]
    return float((w * xx).sum() / w.sum()), float((w * yy).sum() / w.sum())


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_warped_image_matches_the_new_calibration(seed):
    """A point seen at pixel u by the original camera appears where the augmented K, T_body_cam project it."""
    aug = RigAugment(zoom=(1.0, 1.4), mount_rot_sigma_deg=4.0)
    Ks, Ts = _rig(1)
    p = np.array([[8.0, 0.6, 1.2]])  # body frame, in front of camera 0
    uv0, ok0 = _project(p, Ks, Ts)
    assert ok0.all()
    img = _blob_image(*uv0[0, 0])
    out, Ks1, Ts1, kept = aug.apply([img], Ks, Ts, np.random.default_rng(seed))
    assert kept.all() and out[0].shape == img.shape
    assert not np.allclose(Ts1, Ts) and not np.allclose(Ks1, Ks)  # something was changed
    uv1, ok1 = _project(p, Ks1, Ts1)
    assert ok1.all()
    # the blob keeps its centre (up to the warp's resampling): within 0.15 px of the projection
    cu, cv = _centroid(out[0], *uv1[0, 0])
    assert math.hypot(cu - uv1[0, 0, 0], cv - uv1[0, 0, 1]) < 0.15
    # and it moved: the augmentation is not the identity in the image either
    assert math.hypot(uv1[0, 0, 0] - uv0[0, 0, 0], uv1[0, 0, 1] - uv0[0, 0, 1]) > 0.5
    # the rotation is about the optical centre: the camera position is unchanged
    np.testing.assert_allclose(Ts1[0, :3, 3], Ts[0, :3, 3], atol=1e-6)


def test_zoom_is_a_crop_inside_the_image():
    """Zoom alone (s >= 1): the new focal length is s f and the new image lies inside the old one (no border)."""
    aug = RigAugment(zoom=(1.5, 1.5))
    Ks, Ts = _rig(1)
    img = np.random.default_rng(0).uniform(0.2, 0.8, (H, W, 3)).astype(np.float32)
    for seed in range(5):
        out, Ks1, Ts1, _ = aug.apply([img], Ks, Ts, np.random.default_rng(seed))
        np.testing.assert_allclose(Ks1[0, 0, 0], 1.5 * K[0, 0], rtol=1e-6)
        np.testing.assert_allclose(Ks1[0, 1, 1], 1.5 * K[1, 1], rtol=1e-6)
        np.testing.assert_allclose(Ts1, Ts, atol=1e-6)
        # corners of the new image map back inside the old image
        Kinv = np.linalg.inv(Ks1[0].astype(np.float64))
        for u, v in [(-0.5, -0.5), (W - 0.5, -0.5), (-0.5, H - 0.5), (W - 0.5, H - 0.5)]:
            q = K @ Kinv @ np.array([u, v, 1.0])
            assert -0.5 - 1e-6 <= q[0] <= W - 0.5 + 1e-6 and -0.5 - 1e-6 <= q[1] <= H - 0.5 + 1e-6
        assert out[0].min() >= 0.2 - 1e-6 and out[0].max() <= 0.8 + 1e-6  # resampled from inside the image


def test_calibration_noise_changes_only_the_recorded_extrinsics():
    sigma_deg, sigma_m = 2.0, 0.1
    aug = RigAugment(calib_rot_sigma_deg=sigma_deg, calib_trans_sigma_m=sigma_m)
    Ks, Ts = _rig(4)
    imgs = [np.full((H, W, 3), 0.25 * v, np.float32) for v in range(4)]
    rng = np.random.default_rng(0)
    angles, shifts = [], []
    for _ in range(500):
        out, Ks1, Ts1, kept = aug.apply(imgs, Ks, Ts, rng)
        assert all(o is i for o, i in zip(out, imgs)) and kept.all()
        np.testing.assert_array_equal(Ks1, Ks.astype(np.float32))
        for v in range(4):
            dR = Ts[v, :3, :3].T @ Ts1[v, :3, :3].astype(np.float64)  # camera-frame rotation
            angles.append(matrix_to_euler(dR))
            shifts.append(Ts1[v, :3, 3] - Ts[v, :3, 3])
    std_deg = np.degrees(np.std(np.array(angles), axis=0))
    std_m = np.std(np.array(shifts), axis=0)
    np.testing.assert_allclose(std_deg, sigma_deg, rtol=0.1)
    np.testing.assert_allclose(std_m, sigma_m, rtol=0.1)


def test_camera_dropout_keeps_at_least_one_camera():
    p, V, n = 0.5, 4, 4000
    aug = RigAugment(camera_dropout_p=p)
    Ks, Ts = _rig(V)
    imgs = [np.zeros((8, 8, 3), np.float32)] * V
    rng = np.random.default_rng(1)
    kept = np.stack([aug.apply(imgs, Ks, Ts, rng)[3] for _ in range(n)])
    assert kept.any(axis=1).all()
    # P(kept) = (1 - p) + p^V / V (the forced camera when all were dropped)
    assert abs(kept.mean() - ((1 - p) + p**V / V)) < 0.02


def test_zero_strength_draws_nothing():
    """An enabled augmentation of strength 0 leaves the generator untouched (so does 'off': no object at all)."""
    aug = RigAugment()
    Ks, Ts = _rig(2)
    rng = np.random.default_rng(5)
    imgs = [np.ones((4, 4, 3), np.float32)] * 2
    out, Ks1, Ts1, kept = aug.apply(imgs, Ks, Ts, rng)
    assert rng.random() == np.random.default_rng(5).random()
    assert all(o is i for o, i in zip(out, imgs)) and kept.all()
    np.testing.assert_allclose(Ts1, Ts, atol=1e-6)
    np.testing.assert_allclose(Ks1, Ks, atol=1e-5)
    assert RigAugment.from_config(None) is None
    assert RigAugment.from_config({"enabled": False, "camera_dropout_p": 0.5}) is None


@pytest.mark.parametrize(
    "cfg, match",
    [
        ({"enabled": True, "dropout": 0.2}, r"datamodule\.augment\.rig: unknown key\(s\) \['dropout'\]"),
        ({"enabled": True, "zoom": [0.8, 1.2]}, r"datamodule\.augment\.rig\.zoom: expected \[min, max\] with 1 <= min"),
        ({"enabled": True, "camera_dropout_p": 1.0}, r"datamodule\.augment\.rig\.camera_dropout_p"),
        ({"enabled": True, "mount_rot_sigma_deg": -1}, r"datamodule\.augment\.rig\.mount_rot_sigma_deg"),
    ],
)
def test_bad_config_names_the_key(cfg, match):
    with pytest.raises(ConfigError, match=match):
        RigAugment.from_config(cfg)


RIG_ON = {
    "enabled": True,
    "color_jitter": {"brightness": 0.0, "contrast": 0.0, "saturation": 0.0},
    "erase_p": 0.0,
    "random_yaw": False,
}


def _dm(root, rig, **kw):
    return PlaceDataModule(
        data_config(root), batch_size=8, num_workers=0, input="images", seed=0, augment={**RIG_ON, "rig": rig}, **kw
    )


def test_training_samples_carry_the_augmented_rig(place_world):
    dm = _dm(place_world, {"enabled": True, "camera_dropout_p": 0.5, "zoom": [1.0, 1.3], "mount_rot_sigma_deg": 3.0})
    dm.setup("fit")
    ds, plain = dm.train_set, dm.val_set
    assert ds.rig_augment is not None and plain.rig_augment is None  # training only
    dropped = 0
    for seed in range(12):
        a = ds[(3, seed)]
        b = ds[(3, seed)]
        torch.testing.assert_close(a[keys.IMAGES], b[keys.IMAGES])  # reproducible per sample seed
        valid = a[keys.IMAGE_VALID]
        assert valid.any()
        dropped += int((~valid).sum())
        assert (a[keys.IMAGES][~valid] == 0).all()
        Ks, Ts = ds._calib[int(ds.split.session_id[3])][1:3]
        assert not torch.allclose(a[keys.T_BODY_CAM], torch.from_numpy(Ts))
        assert not torch.allclose(a[keys.INTRINSICS], torch.from_numpy(Ks))
    assert dropped > 0


def test_disabled_rig_augment_gives_the_unaugmented_samples(place_world):
    off = _dm(place_world, {"enabled": False, "camera_dropout_p": 0.5})
    zero = _dm(place_world, {"enabled": True})
    absent = PlaceDataModule(
        data_config(place_world), batch_size=8, num_workers=0, input="images", seed=0, augment=RIG_ON
    )
    for dm in (off, zero, absent):
        dm.setup("fit")
    assert off.train_set.rig_augment is None and absent.train_set.rig_augment is None
    for seed in (0, 7):
        ref = absent.train_set[(5, seed)]
        for dm in (off, zero):
            s = dm.train_set[(5, seed)]
            for k in (keys.IMAGES, keys.INTRINSICS, keys.T_BODY_CAM, keys.IMAGE_VALID, keys.YAW):
                torch.testing.assert_close(s[k], ref[k], atol=1e-6, rtol=0)


def test_panorama_input_refuses_the_rig_augment(place_world):
    dm = _dm(place_world, {"enabled": True, "zoom": [1.0, 1.2]}, panorama_size=(32, 128))
    dm.input = "panorama"
    with pytest.raises(ConfigError, match=r"datamodule\.augment\.rig.*panorama"):
        dm.setup("fit")
