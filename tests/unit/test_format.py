"""The place-dataset format: round trip and every validation error."""

import json

import numpy as np
import pytest

from bevpr.data.format import (
    COMPLETE_MARKER,
    CameraCalibration,
    PlaceDatasetError,
    RigCalibration,
    SessionWriter,
    atomic_write_bytes,
    read_dataset,
    read_session,
    write_dataset_manifest,
    write_image,
)
from bevpr.geometry.transforms import euler_to_matrix, make_se3, matrix_to_quat

W, H = 12, 8


def rig():
    K = [[10.0, 0, 5.5], [0, 10.0, 3.5], [0, 0, 1]]
    cams = tuple(
        CameraCalibration(
            name, np.array(K), W, H, make_se3(euler_to_matrix(-np.pi / 2, 0, -np.pi / 2 + yaw), [0, 0, 1.5])
        )
        for name, yaw in (("front", 0.0), ("left", np.pi / 2))
    )
    return RigCalibration(cams, make_se3(np.eye(3), [0, 0, 1.8]))


def images(seed):
    rng = np.random.default_rng(seed)
    return {n: rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for n in ("front", "left")}


def write_session(root, n=3, scans=True):
    w = SessionWriter(root, "s0", rig())
    for i in range(n):
        q = matrix_to_quat(euler_to_matrix(0, 0, 0.3 * i))
        scan = np.random.default_rng(i).normal(size=(5 + i, 4)).astype(np.float32) if scans else None
        w.add_frame(
            i,
            1_000_000 * i,
            (i * 1.0, 2.0, 0.0),
            q,
            "train" if i else "val",
            images(i),
            scan,
            extras={"reversed": i % 2},
        )
    w.finalize()
    write_dataset_manifest(root, "toy", ["s0"])
    return root / "s0"


def test_round_trip(tmp_path):
    d = write_session(tmp_path)
    ds = read_dataset(tmp_path)
    s = ds["s0"]
    assert len(s) == 3 and s.calibration.camera_names == ["front", "left"]
    np.testing.assert_allclose(s.yaw, [0.0, 0.3, 0.6])
    np.testing.assert_allclose(s.xy, [[0, 2], [1, 2], [2, 2]])
    assert list(s.regions) == ["val", "train", "train"] and s.frames[1].extras == {"reversed": "1"}
    for i in range(3):
        got = s.load_images(i)
        exp = images(i)
        assert np.array_equal(got[0], exp["front"]) and np.array_equal(got[1], exp["left"])
        np.testing.assert_array_equal(
            s.load_scan(i), np.random.default_rng(i).normal(size=(5 + i, 4)).astype(np.float32)
        )
    np.testing.assert_allclose(s.calibration.cameras[1].T_body_cam, rig().cameras[1].T_body_cam)
    np.testing.assert_allclose(s.calibration.T_body_lidar, rig().T_body_lidar)
    assert not list(d.rglob("*.tmp")), "temporary files left behind"


def test_missing_image_and_scan(tmp_path):
    d = write_session(tmp_path)
    (d / "images/left/000001.png").unlink()
    with pytest.raises(PlaceDatasetError, match=r"000001\.png: image file is missing.*camera 'left'"):
        read_session(d)
    d2 = write_session(tmp_path / "b")
    (d2 / "scans/000002.npy").unlink()
    with pytest.raises(PlaceDatasetError, match=r"000002\.npy: scan file is missing"):
        read_session(d2)


def test_image_size_disagrees_with_calibration(tmp_path):
    d = write_session(tmp_path)
    write_image(d / "images/front/000002.png", np.zeros((H + 1, W, 3), np.uint8))
    s = read_session(d)
    with pytest.raises(PlaceDatasetError, match=r"000002\.png: image is 12x9.*camera 'front' says width=12, height=8"):
        s.load_images(2)


def _edit_csv(d, line, column, value):
    rows = (d / "frames.csv").read_text().splitlines()
    header = rows[0].split(",")
    fields = rows[line - 1].split(",")
    fields[header.index(column)] = value
    rows[line - 1] = ",".join(fields)
    (d / "frames.csv").write_text("\n".join(rows) + "\n")


def test_non_finite_pose(tmp_path):
    d = write_session(tmp_path)
    _edit_csv(d, 3, "y", "nan")
    with pytest.raises(PlaceDatasetError, match=r"frames\.csv: line 3 \(frame 1\): non-finite pose field\(s\) \['y'\]"):
        read_session(d)


def test_pose_rotation_not_orthonormal(tmp_path):
    d = write_session(tmp_path)
    _edit_csv(d, 2, "qw", "2.0")
    with pytest.raises(PlaceDatasetError, match=r"line 2 \(frame 0\): pose quaternion has norm .* not orthonormal"):
        read_session(d)


def test_calibration_rotation_not_orthonormal(tmp_path):
    d = write_session(tmp_path)
    cal = json.loads((d / "calibration.json").read_text())
    cal["cameras"][1]["T_body_cam"][0][0] *= 1.1
    (d / "calibration.json").write_text(json.dumps(cal))
    with pytest.raises(
        PlaceDatasetError,
        match=r"calibration\.json: cameras\[1\] \('left'\)\.T_body_cam: rotation part is not orthonormal",
    ):
        read_session(d)


def test_empty_session(tmp_path):
    with pytest.raises(PlaceDatasetError, match="refusing to write an empty session"):
        SessionWriter(tmp_path, "empty", rig()).finalize()
    d = write_session(tmp_path)
    header = (d / "frames.csv").read_text().splitlines()[0]
    (d / "frames.csv").write_text(header + "\n")
    with pytest.raises(PlaceDatasetError, match=r"frames\.csv: session is empty \(no frames\)"):
        read_session(d)


def test_unknown_camera_name(tmp_path):
    d = write_session(tmp_path)
    text = (d / "frames.csv").read_text().replace("image_left", "image_rear", 1)
    (d / "frames.csv").write_text(text)
    with pytest.raises(PlaceDatasetError, match=r"column 'image_rear' names unknown camera 'rear'"):
        read_session(d)
    w = SessionWriter(tmp_path, "s1", rig())
    with pytest.raises(PlaceDatasetError, match=r"unknown camera name\(s\) \['rear'\]"):
        w.add_frame(0, 0, (0, 0, 0), (1, 0, 0, 0), "train", {"rear": np.zeros((H, W, 3), np.uint8)})


def test_interrupted_write_is_incomplete(tmp_path):
    d = write_session(tmp_path)
    # a rewrite starts: the marker goes first, so a crash before finalize leaves an incomplete session
    w = SessionWriter(tmp_path, "s0", rig())
    w.add_frame(0, 0, (0, 0, 0), (1, 0, 0, 0), "train", images(0))
    assert not (d / COMPLETE_MARKER).exists()
    with pytest.raises(PlaceDatasetError, match="session is incomplete"):
        read_session(d)
    assert w.has_frame(0, with_scan=False) and not w.has_frame(5, with_scan=False)


def test_atomic_write_keeps_old_content_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"old")

    class Boom(Exception):
        pass

    def fail(*a, **k):
        raise Boom

    monkeypatch.setattr("os.replace", fail)
    with pytest.raises(Boom):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old" and not list(tmp_path.glob("*.tmp"))


def test_unknown_session_and_missing_manifest(tmp_path):
    write_session(tmp_path)
    with pytest.raises(PlaceDatasetError, match="unknown session 'nope'"):
        read_dataset(tmp_path, ["nope"])
    with pytest.raises(PlaceDatasetError, match="dataset manifest is missing"):
        read_dataset(tmp_path / "elsewhere")
