"""Own-rig import: the documented layout converts, undistorts, moves scans to the body frame, checks out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bevpr.data import calibration_check, own_rig
from bevpr.data.format import read_dataset
from bevpr.data.raw_utils import CalibrationMismatchError, RawDataError
from tests.fixtures.images import bright_centroid
from tests.fixtures.own_rig_raw import CAMS, write_own_rig


def test_own_rig_converts_and_dots_match(tmp_path):
    info = write_own_rig(tmp_path / "raw")
    root = own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "out", image_size=[24, 32], image_ext=".png")
    sess = read_dataset(root)["run1"]
    assert len(sess) == 3 and sess.regions.tolist() == ["test", "train", "train"]
    assert sess.yaw[2] == pytest.approx(0.2)
    np.testing.assert_allclose(sess.load_scan(0)[:2, :3], [info["dot_body"][n] for n in CAMS], atol=1e-5)
    for i in range(3):
        _, proj = calibration_check.project_scan(sess, i)
        for v, (img, (uv, _, idx)) in enumerate(zip(sess.load_images(i), proj)):
            j = np.flatnonzero(idx == v)
            assert len(j) == 1
            assert np.linalg.norm(uv[j[0]] - bright_centroid(img)) < 0.5
    summary = calibration_check.check_dataset(root, tmp_path / "ov", frames=1)
    assert Path(summary["sessions"]["run1"]["overlays"][0]).is_file()


def test_own_rig_without_lidar_and_with_regions(tmp_path):
    write_own_rig(tmp_path / "raw", lidar=False, n_frames=3)
    regions = {
        "test": {"center": [0.0, 0.5], "radius": 1.0, "buffer": 1.5},
        "val": {"center": [4.0, 0.5], "radius": 1.0, "buffer": 0.5},
    }
    root = own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "out", regions=regions, image_ext=".png")
    sess = read_dataset(root)["run1"]
    assert sess.regions.tolist() == ["test", "buffer", "val"]
    assert sess.scan_path(0) is None
    assert sess.load_images(0)[0].shape == (30, 40, 3)
    man = json.loads((root / "dataset.json").read_text())
    assert man["source"] == "own rig"


def test_own_rig_bad_input(tmp_path):
    import cv2

    write_own_rig(tmp_path / "raw", n_frames=3)
    imgs = sorted((tmp_path / "raw" / "run1" / "left").glob("*.png"))
    imgs[1].unlink()
    root = own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "out", image_ext=".png")
    rep = json.loads((root / "conversion_report.json").read_text())
    assert rep["skipped"]["run1: missing left image within 20000 us"] == 1
    assert len(read_dataset(root)["run1"]) == 2
    cv2.imwrite(str(imgs[0]), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(CalibrationMismatchError, match=imgs[0].name):
        own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "out", image_ext=".png", overwrite=True)
    (tmp_path / "raw" / "rig.json").unlink()
    with pytest.raises(RawDataError, match=r"rig\.json.*missing"):
        own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "out")
