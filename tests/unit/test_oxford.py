"""Oxford Radar RobotCar converter: readers, demosaic, LUTs, extrinsics, INS interpolation, end to end, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from bevpr.data import oxford
from bevpr.data.format import read_dataset
from bevpr.data.raw_utils import CalibrationMismatchError, RawDataError, interpolate_poses
from bevpr.geometry.camera import project_points
from bevpr.geometry.transforms import matrix_to_quat, quat_to_matrix, yaw_of_quat
from tests.fixtures.images import bright_centroid
from tests.fixtures.oxford_raw import BACKGROUND_RGB, CAMERAS, E0, N0, make_cfg, mosaic, vehicle_pose, write_oxford_raw

SESSIONS = ("2019-01-11-13-24-51", "2019-01-15-13-06-37")
F = np.diag([1.0, -1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    d = tmp_path_factory.mktemp("oxford")
    fx = write_oxford_raw(d / "raw")
    return fx, oxford.prepare_oxford(make_cfg(fx.raw, d / "out"), {"preview": True})


# --------------------------------------------------------------------------------------------- readers
def test_read_velodyne_bin_planar(tmp_path):
    p = tmp_path / "1547213091000000.bin"
    np.array([1, 2, 3, 10, 20, 30, -1, -2, -3, 0.1, 0.2, 0.3], "<f4").tofile(p)
    pts = oxford.read_velodyne_bin(p)
    assert pts.dtype == np.float32
    np.testing.assert_allclose(pts, [[1, 10, -1, 0.1], [2, 20, -2, 0.2], [3, 30, -3, 0.3]], rtol=1e-6)
    p.write_bytes(p.read_bytes()[:-4])
    with pytest.raises(RawDataError, match=r"1547213091000000\.bin.*truncated"):
        oxford.read_velodyne_bin(p)


@pytest.mark.parametrize("pattern", ["gbrg", "rggb"])
def test_demosaic_recovers_colour(pattern):
    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[...] = (200, 100, 30)
    out = oxford.demosaic(mosaic(rgb, pattern), pattern)
    np.testing.assert_array_equal(out[2:-2, 2:-2], rgb[2:-2, 2:-2])


def test_models_luts_timestamps(tmp_path):
    fx = write_oxford_raw(tmp_path / "raw", sessions=("2019-01-11-13-24-51",), n_frames=2)
    K, G = oxford.read_camera_model(fx.raw / "models", "mono_rear")
    np.testing.assert_allclose(K, [[7.5, 0, 12.1], [0, 7.5, 11.6], [0, 0, 1]])
    np.testing.assert_allclose(G[:3, :3], [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    mu, mv = oxford.read_distortion_lut(fx.raw / "models" / "mono_rear_distortion_lut.bin", 24, 24)
    from tests.fixtures.nclt_raw import distortion

    _, _, dr, dc = distortion(24, 24)
    np.testing.assert_allclose(mu, dc, atol=1e-5)
    np.testing.assert_allclose(mv, dr, atol=1e-5)
    with pytest.raises(CalibrationMismatchError, match=r"mono_rear_distortion_lut\.bin.*32x24"):
        oxford.read_distortion_lut(fx.raw / "models" / "mono_rear_distortion_lut.bin", 32, 24)
    ts = oxford.read_timestamps(fx.trav("2019-01-11-13-24-51") / "stereo.timestamps")
    assert ts.tolist() == fx.left_ts["2019-01-11-13-24-51"]


def test_camera_extrinsics_conventions(tmp_path):
    fx = write_oxford_raw(tmp_path / "raw", sessions=(), n_frames=0)
    cfg = OmegaConf.to_container(make_cfg(fx.raw, tmp_path / "o"), resolve=True)
    expect = {"stereo_centre": 0.0, "mono_left": 90.0, "mono_rear": 180.0, "mono_right": -90.0}
    for name, bearing in expect.items():
        c = oxford.camera_calibration(name, cfg["convert"]["cameras"][name], fx.raw, cfg["convert"], (10, 20))
        z = c.T_body_cam[:3, 2]
        b = np.degrees(np.arctan2(z[1], z[0]))
        assert abs((b - bearing + 180) % 360 - 180) < 25, (name, b)
        assert c.T_body_cam[:3, 1] @ [0, 0, 1] < -0.8  # image down ~ body down
    # mono_left sits on the left of the vehicle (y > 0 in our body frame), mono_rear behind it
    cl = oxford.camera_calibration(
        "mono_left", cfg["convert"]["cameras"]["mono_left"], fx.raw, cfg["convert"], (10, 20)
    )
    np.testing.assert_allclose(cl.T_body_cam[:3, 3], [-1.54, 0.60, -0.21], atol=0.02)
    # every camera gets its own crop/resize factors: mono 24x12 -> 20x10 is 5/6, stereo 32x16 -> 20x10 is 5/8
    for name in ("mono_left", "mono_rear", "mono_right"):
        c = oxford.camera_calibration(name, cfg["convert"]["cameras"][name], fx.raw, cfg["convert"], (10, 20))
        f0, cx0, cy0 = CAMERAS[name][6]
        np.testing.assert_allclose(c.K[0, 0], f0 * 5 / 6)
        np.testing.assert_allclose(c.K[:2, 2], [5 / 6 * (cx0 + 0.5) - 0.5, 5 / 6 * (cy0 - 6 + 0.5) - 0.5])
    c = oxford.camera_calibration(
        "stereo_centre", cfg["convert"]["cameras"]["stereo_centre"], fx.raw, cfg["convert"], (10, 20)
    )
    np.testing.assert_allclose(c.K[1, 1], 14.0 * 5 / 8)


# --------------------------------------------------------------------------------------------- poses
def test_pose_interpolation_hand_computed():
    t = np.array([1000, 2000, 3000], np.int64)
    pos = np.array([[0.0, 0.0, 0.0], [10.0, -4.0, 2.0], [10.0, -4.0, 2.0]])
    q = matrix_to_quat(np.stack([np.eye(3), quat_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]), np.eye(3)]))
    p, qq, ok = interpolate_poses(t, pos, q, np.array([1250, 1999, 2000, 999, 3001, 2600]), max_gap_us=1000)
    assert ok.tolist() == [True, True, True, False, False, True]
    np.testing.assert_allclose(p[0], [2.5, -1.0, 0.5])  # a quarter of the way (no floor division)
    assert yaw_of_quat(qq[0]) == pytest.approx(np.pi / 8)  # slerp: a quarter of 90 degrees
    assert yaw_of_quat(qq[5]) == pytest.approx(np.pi / 2 * 0.4)
    np.testing.assert_allclose(p[2], pos[1])
    _, _, ok2 = interpolate_poses(t, pos, q, np.array([1250]), max_gap_us=999)
    assert not ok2[0]  # gap larger than allowed


def test_ins_csv_to_map_frame(tmp_path):
    p = tmp_path / "ins.csv"
    p.write_text(
        ",".join(oxford.INS_COLUMNS) + "\n"
        "1000,INS_SOLUTION_GOOD,0,0,0,5735410.0,620004.0,-60.0,30U,0,0,0,0.0,0.0,0.5\n"
        "1500,INS_ALIGNMENT_COMPLETE,0,0,0,1,1,1,30U,0,0,0,0,0,0\n"
        "2000,INS_SOLUTION_GOOD,0,0,0,nan,620004.0,-60.0,30U,0,0,0,0.0,0.0,0.5\n"
    )
    t, v, dropped = oxford.read_ins(p)
    assert t.tolist() == [1000] and dropped == 2
    pos, q = oxford.ins_to_map(v, np.eye(4), (5735400.0, 620000.0))
    np.testing.assert_allclose(pos[0], [10.0, -4.0, 60.0])  # x = N - N0, y = -(E - E0), z = -down
    assert yaw_of_quat(q[0]) == pytest.approx(-0.5)


# --------------------------------------------------------------------------------------------- end to end
def test_lidar_dots_project_onto_image_dots(converted):
    fx, root = converted
    ds = read_dataset(root)
    n = 0
    for _si, s in enumerate(SESSIONS):
        sess = ds[s]
        names = sess.calibration.camera_names
        K = torch.tensor(sess.calibration.intrinsics())[None]
        T = torch.tensor(sess.calibration.extrinsics())[None]
        for i in range(len(sess)):
            scan = sess.load_scan(i)
            uv, _, valid = project_points(torch.tensor(scan[:, :3]), K, T, (10, 20))
            for v, img in enumerate(sess.load_images(i)):
                j = fx.dot_index[names[v]]
                np.testing.assert_allclose(scan[j, :3], F[:3, :3] @ fx.dot_vehicle[names[v]], atol=3e-3)
                assert bool(valid[0, v, j])
                err = np.linalg.norm(uv[0, v, j].numpy() - bright_centroid(img))
                assert err < 0.6, f"{s} frame {i} {names[v]}: {uv[0, v, j]} vs {bright_centroid(img)}"
                n += 1
            # demosaic pattern and channel order: the background keeps its colour
            bg = np.median(sess.load_images(i)[0][4:7, 1:4].reshape(-1, 3), axis=0)
            np.testing.assert_allclose(bg, BACKGROUND_RGB, atol=3)
    assert n == 2 * 10 * 4


def test_frames_poses_and_regions(converted):
    fx, root = converted
    ds = read_dataset(root)
    man = json.loads((Path(root) / "dataset.json").read_text())
    assert man["map_origin_utm"] == [N0, E0]
    assert len(list((Path(root) / "preview").rglob("*.png"))) == 2  # options.preview: one overlay per session
    for si, s in enumerate(SESSIONS):
        sess = ds[s]
        assert len(sess) == 10
        assert sess.timestamps_us.tolist() == fx.left_ts[s]
        for i, t in enumerate(fx.left_ts[s]):
            T_wv = vehicle_pose(t, si)
            T_wv[:2, 3] -= [N0, E0]
            T_mb = F @ T_wv @ F
            np.testing.assert_allclose(sess.T_map_body(i), T_mb, atol=1e-6)
        # east 1 m per frame -> map y decreasing by 1 m; session 2 starts 0.3 m north
        np.testing.assert_allclose(np.diff(sess.positions[:, 1]), -1.0, atol=0.02)
        ne = np.array([vehicle_pose(t, si)[:2, 3] for t in fx.left_ts[s]])
        dt = np.linalg.norm(ne - [N0, E0], axis=1)
        dv = np.linalg.norm(ne - [N0, E0 + 7.0], axis=1)
        expect = np.where(
            dt < 2.5,
            "test",
            np.where(dt < 4.5, "buffer", np.where(dv < 1.5, "val", np.where(dv < 2.5, "buffer", "train"))),
        )
        assert sess.regions.tolist() == expect.tolist(), s
        assert {"test", "val", "train", "buffer"} <= set(expect.tolist())


# --------------------------------------------------------------------------------------------- bad input
def test_bad_input(tmp_path):
    s = SESSIONS[0]
    fx = write_oxford_raw(tmp_path / "raw", sessions=(s,), n_frames=6)
    tr = fx.trav(s)
    ts = fx.left_ts[s]
    (tr / "mono_rear" / f"{ts[2]}.png").unlink()
    p = tr / "velodyne_left" / f"{ts[4]}.bin"
    p.write_bytes(p.read_bytes()[:-6])
    cfg = make_cfg(fx.raw, tmp_path / "out", sessions=(s,))
    root = oxford.prepare_oxford(cfg, {})
    rep = json.loads((root / "conversion_report.json").read_text())
    assert rep["skipped"][f"{s}: missing mono_rear image within 50000 us"] == 1
    assert rep["skipped"][f"{s}: truncated velodyne_left .bin (size not a multiple of 16 bytes)"] == 1
    assert f"{ts[4]}.bin" in json.dumps(rep["examples"])
    assert len(read_dataset(root)[s]) == 4
    # strict: the first problem is an error naming the file
    cfg.convert.strict = True
    with pytest.raises(RawDataError, match=rf"velodyne_left/{ts[4]}\.bin"):
        oxford.prepare_oxford(cfg, {"overwrite": True})
    p.write_bytes(p.read_bytes() + b"\0" * 10)  # repaired: 196 -> not yet; pad to a whole record
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 16 * 16])
    with pytest.raises(RawDataError, match=rf"mono_rear/{ts[2]}\.png.*missing"):
        oxford.prepare_oxford(cfg, {"overwrite": True})
    cfg.convert.strict = False
    # an image whose size does not match its camera model
    cv2.imwrite(str(tr / "mono_left" / f"{ts[0]}.png"), np.zeros((20, 24), np.uint8))
    with pytest.raises(CalibrationMismatchError, match=rf"mono_left/{ts[0]}\.png.*24x20.*24x24"):
        oxford.prepare_oxford(cfg, {"overwrite": True})
    # a missing calibration file
    (fx.raw / "extrinsics" / "velodyne_right.txt").unlink()
    with pytest.raises(RawDataError, match=r"velodyne_right\.txt.*missing"):
        oxford.prepare_oxford(cfg, {})
