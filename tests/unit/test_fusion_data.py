"""The data path of fusion=lidar: missing scans surface as PlaceDatasetError naming the file; NaN rows in
a stored scan never reach the model's weights; over-cap scans are subsampled, not truncated."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bevpr.data import keys
from bevpr.data.datamodule import PlaceDataModule
from bevpr.data.format import PlaceDatasetError
from bevpr.models.lidar.points import sanitize_points
from bevpr.models.lidar.polar_pillars import PolarPillarsEncoder
from tests.fixtures import place_world


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return place_world.write_place_dataset(
        tmp_path_factory.mktemp("fusion_data") / "ds", step=6.0, length=120.0, width=32, height=16, with_scans=True
    )


def datamodule(root, **over):
    data = place_world.data_config(root, image_size=[16, 32], **over)
    return PlaceDataModule(data, batch_size=4, num_workers=0, load_scans=True, augment={"enabled": False})


def first_scan(root, session="db"):
    return sorted((root / session / "scans").glob("*.npy"))[0]


def test_samples_carry_points_when_the_model_needs_lidar(root):
    dm = datamodule(root)
    dm.setup("fit")
    s = dm.train_set[0]
    assert s[keys.POINTS].shape == (128, 4) and s[keys.POINTS_VALID].dtype == torch.bool
    assert s[keys.POINTS_VALID].any()


def test_missing_scan_file_names_the_file(root, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    victim = first_scan(copy)
    victim.unlink()
    # when the dataset is read (DataModule setup)
    with pytest.raises(PlaceDatasetError, match=victim.name) as err:
        datamodule(copy).setup("fit")
    assert "scan file is missing" in str(err.value)


def test_scan_removed_after_setup_names_the_file(root, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    dm = datamodule(copy)
    dm.setup("fit")
    sess = dm.train_set.split.sessions[0]
    victim = sess.scan_path(0)
    victim.unlink()
    with pytest.raises(PlaceDatasetError, match=victim.name):
        for i in range(len(dm.train_set)):
            dm.train_set[i]


def test_nan_rows_of_a_stored_scan_are_masked_by_the_encoder(root, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(root, copy)
    scan = first_scan(copy)
    pts = np.load(scan)
    dirty = pts.copy()
    dirty[::3, 1] = np.nan
    dirty[1::5, 2] = np.inf
    np.save(scan, dirty)
    dm = datamodule(copy, max_points=4096)
    dm.setup("fit")
    ds = dm.train_set
    i = next(
        i for i in range(len(ds)) if ds.split.sessions[ds.split.session_id[i]].scan_path(int(ds.split.frame[i])) == scan
    )
    s = ds[i]
    enc = PolarPillarsEncoder(num_rings=8, num_sectors=24, bev_range=32.0, z_range=(0.0, 8.0), num_heights=4).eval()
    clean = torch.from_numpy(sanitize_points(dirty))
    with torch.no_grad():
        got = enc(s[keys.POINTS][None], s[keys.POINTS_VALID][None])
        want = enc(clean[None])
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_over_cap_scans_are_a_random_subset_not_the_first_points(root):
    dm = datamodule(root, max_points=32)
    dm.setup("fit")
    ds = dm.train_set
    sess = ds.split.sessions[ds.split.session_id[0]]
    full = sess.load_scan(int(ds.split.frame[0]))
    assert len(full) > 32
    s = ds[0]
    got = s[keys.POINTS][s[keys.POINTS_VALID]].numpy()
    assert len(got) == 32
    assert not np.allclose(got, full[:32])
    # every kept point is a point of the scan
    d = np.abs(got[:, None, :] - full[None]).sum(-1).min(1)
    assert (d < 1e-5).all()
