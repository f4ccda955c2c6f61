"""DataModule, dataset samples, panorama and random-yaw augmentation."""

import math

import numpy as np
import pytest
import torch

from bevpr.data import keys
from bevpr.data.augment import rotate_body_frame
from bevpr.data.datamodule import PlaceDataModule
from bevpr.data.format import PlaceDatasetError
from bevpr.data.panorama import PanoramaProjector, roll_for_yaw, yaw_to_columns
from tests.fixtures.place_world import data_config, make_rig, write_place_dataset


@pytest.fixture(scope="module")
def root(place_world):
    return place_world


def _dm(root, **kw):
    args = dict(batch_size=8, num_workers=0, input="images", seed=0)
    args.update(kw)
    return PlaceDataModule(data_config(root), **args)


def test_splits_follow_regions(root):
    dm = _dm(root)
    dm.setup(None)
    tr, va, te = dm.train_set.split, dm.val_set.split, dm.test_set.split
    assert (tr.xy[:, 0] < 60).all()
    assert ((va.xy[:, 0] >= 66) & (va.xy[:, 0] < 90)).all()
    assert (te.xy[:, 0] >= 96).all()
    assert {tr.session_name(i) for i in range(len(tr))} == {"db", "query"}
    assert {va.session_name(i) for i in va.db_idx} == {"db"} and {va.session_name(i) for i in va.query_idx} == {"query"}
    # positives: within 2 m, never self
    for i, p in enumerate(dm.train_positives):
        assert i not in p
        assert (np.linalg.norm(tr.xy[p] - tr.xy[i], axis=1) <= 2.0).all()


def test_train_batch_keys_and_shapes(root):
    dm = _dm(root, load_scans=True)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert b[keys.IMAGES].shape == (8, 4, 3, 32, 64) and b[keys.IMAGES].dtype == torch.float32
    assert b[keys.INTRINSICS].shape == (8, 4, 3, 3) and b[keys.T_BODY_CAM].shape == (8, 4, 4, 4)
    assert b[keys.IMAGE_VALID].all()
    assert b[keys.POINTS].shape == (8, 128, 4) and b[keys.POINTS_VALID].dtype == torch.bool
    assert b[keys.POINTS_VALID].sum(1).max() <= 128 and b[keys.POINTS_VALID].sum(1).min() >= 50
    assert b[keys.POSITION].shape == (8, 2) and b[keys.INDEX].dtype == torch.long


def test_random_yaw_is_exact_and_off_at_evaluation(root):
    dm = _dm(root, load_scans=True)
    dm.setup("fit")
    ds = dm.train_set
    i = 3
    a = ds[(i, 123)]
    plain = dm.val_set  # no augmentation on evaluation sets
    assert plain.random_yaw is False and plain.camera_augment is None
    # reconstruct d from the yaw change and check every transform against it
    yaw0 = float(ds.split.yaw[i])
    d = math.remainder(yaw0 - float(a[keys.YAW]), 2 * math.pi)
    Rz = torch.tensor(
        [[math.cos(d), -math.sin(d), 0, 0], [math.sin(d), math.cos(d), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        dtype=torch.float64,
    )
    T0 = torch.from_numpy(ds._calib[ds.split.session_id[i]][2])
    torch.testing.assert_close(a[keys.T_BODY_CAM], (Rz @ T0.double()).float(), atol=1e-5, rtol=0)
    # a map landmark seen through the augmented rig is where the un-augmented rig sees it (images untouched)
    sess = ds.split.sessions[ds.split.session_id[i]]
    T_map_body = sess.T_map_body(ds.split.frame[i])
    T_map_body_aug = T_map_body @ np.linalg.inv(Rz.numpy().astype(np.float64))
    p_map = np.array([5.0, 3.0, 1.0, 1.0]) + np.r_[T_map_body[:3, 3], 0]
    p_cam0 = np.linalg.inv(T_map_body @ T0.numpy()[0]) @ p_map
    p_cam1 = np.linalg.inv(T_map_body_aug @ a[keys.T_BODY_CAM].numpy()[0].astype(np.float64)) @ p_map
    np.testing.assert_allclose(p_cam0, p_cam1, atol=1e-4)
    # yaw of the augmented pose agrees with the new body frame
    assert math.isclose(math.atan2(T_map_body_aug[1, 0], T_map_body_aug[0, 0]), float(a[keys.YAW]), abs_tol=1e-5)
    # same sample seed -> identical sample
    b = ds[(i, 123)]
    torch.testing.assert_close(a[keys.IMAGES], b[keys.IMAGES])
    torch.testing.assert_close(a[keys.POINTS], b[keys.POINTS])


def test_rotate_points_matches_transforms():
    pts = np.array([[1.0, 0.0, 0.5, 0.3], [0.0, 2.0, 1.0, 0.1]], np.float32)
    T, yaw, p2, L2 = rotate_body_frame(math.pi / 2, np.eye(4)[None], 0.25, pts, np.eye(4))
    np.testing.assert_allclose(p2[:, :3], [[0, 1, 0.5], [-2, 0, 1]], atol=1e-6)
    assert p2[0, 3] == np.float32(0.3) and math.isclose(yaw, 0.25 - math.pi / 2)
    np.testing.assert_allclose(L2[:3, :3], T[0, :3, :3])


def test_panorama_yaw_roll_equals_rotated_calibration():
    rig = make_rig(64, 32)
    K, T = rig.intrinsics(), rig.extrinsics()
    Wp = 128
    base = PanoramaProjector(K, T, (32, 64), (32, Wp), (-0.3, 0.3))
    assert base.coverage > 0.99
    k = 7
    d = k * 2 * math.pi / Wp
    T_rot, *_ = rotate_body_frame(d, T, 0.0)
    rot = PanoramaProjector(K, T_rot, (32, 64), (32, Wp), (-0.3, 0.3))
    rng = np.random.default_rng(0)
    imgs = rng.uniform(0, 1, (4, 32, 64, 3)).astype(np.float32)
    assert yaw_to_columns(d, Wp) == k
    np.testing.assert_allclose(roll_for_yaw(base(imgs), k), rot(imgs), atol=1e-4)


def test_panorama_columns_look_at_their_bearing():
    rig = make_rig(64, 32)
    proj = PanoramaProjector(rig.intrinsics(), rig.extrinsics(), (32, 64), (16, 64), (-0.2, 0.2))
    # column j looks at bearing pi - (j + 0.5) 2 pi / W: forward (cam0) at the centre, left (cam1) left of it
    assert proj.camera[8, 32] == 0 and proj.camera[8, 16] == 1 and proj.camera[8, 48] == 3 and proj.camera[8, 1] == 2


def test_panorama_batches_and_calibration_read_once(root, monkeypatch):
    import bevpr.data.format as fmt

    dm = _dm(root, input="panorama", panorama_size=(16, 64))
    dm.setup("fit")
    calls = []
    monkeypatch.setattr(fmt, "read_calibration", lambda *a, **k: calls.append(a) or None)
    b = next(iter(dm.train_dataloader()))
    assert b[keys.PANORAMA].shape == (8, 3, 16, 64) and keys.IMAGES not in b
    assert calls == []  # calibration lives in the sessions read at setup


def test_empty_split_and_no_positive_errors(tmp_path):
    root = write_place_dataset(tmp_path / "a", length=30.0, step=2.0)  # only train-region frames
    with pytest.raises(PlaceDatasetError, match="has no frame in region 'val'"):
        _dm(root).setup("fit")
    far = {"db": {"offset": 0.0}, "query": {"offset": 30.0}}
    root2 = write_place_dataset(tmp_path / "b", sessions=far, length=120.0, step=3.0)
    with pytest.raises(PlaceDatasetError, match="no positives at all"):
        _dm(root2).setup("validate")
    with pytest.raises(PlaceDatasetError, match="train split is empty"):
        _dm(write_place_dataset(tmp_path / "c", length=20, step=2.0, region_fn=lambda x: "test")).setup("fit")
