"""NCLT converter: readers on true-format fixtures, the calibration chain end to end, splits, bad input."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from bevpr.data import nclt
from bevpr.data.format import read_dataset
from bevpr.data.raw_utils import CalibrationMismatchError, RawDataError
from bevpr.geometry.camera import project_points
from bevpr.geometry.transforms import euler_to_matrix, quat_to_matrix, yaw_of_quat
from tests.fixtures.config import compose, compose_train
from tests.fixtures.images import bright_centroid
from tests.fixtures.nclt_raw import make_cfg, write_nclt_raw

SESSIONS = ("2012-02-04", "2012-03-17")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    d = tmp_path_factory.mktemp("nclt")
    fx = write_nclt_raw(d / "raw")
    root = nclt.prepare_nclt(make_cfg(fx.raw, d / "out"), {"workers": 1})
    return fx, root


# --------------------------------------------------------------------------------------------- readers
def test_read_velodyne_sync_known_values(tmp_path):
    raw = [(20000, 0, 65535, 17, 3), (20200, 19500, 20001, 255, 31)]
    p = tmp_path / "1328345000000000.bin"
    p.write_bytes(b"".join(struct.pack("<HHHBB", *r) for r in raw))
    pts = nclt.read_velodyne_sync(p)
    assert pts.dtype == np.float32 and pts.shape == (2, 4)
    expect = [[0.0, -100.0, 227.675, 17], [1.0, -2.5, 0.005, 255]]
    np.testing.assert_allclose(pts, expect, atol=1e-4)
    p.write_bytes(p.read_bytes() + b"\x00\x01\x02")
    with pytest.raises(RawDataError, match=r"1328345000000000\.bin.*truncated"):
        nclt.read_velodyne_sync(p)


def test_ground_truth_to_map_frame(tmp_path):
    p = tmp_path / "groundtruth_x.csv"
    p.write_text("1000,10.0,-5.0,-0.5,0.1,-0.2,0.3\n1001,nan,nan,nan,nan,nan,nan\n1002,11.0,-5.0,-0.5,0.1,-0.2,0.3\n")
    t, v, dropped = nclt.read_ground_truth(p)
    assert dropped == 1 and t.tolist() == [1000, 1002]
    pos, q = nclt.ned_poses_to_map(v)
    np.testing.assert_allclose(pos[0], [10.0, 5.0, 0.5])  # (x, -y, -z)
    F = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(quat_to_matrix(q[0]), F @ euler_to_matrix(0.1, -0.2, 0.3) @ F, atol=1e-12)
    assert yaw_of_quat(q[0]) == pytest.approx(-0.3, abs=1e-2)  # heading 0.3 (toward east) -> yaw -0.3
    # a body-forward vector of the NED pose points the same way in both worlds
    fwd_ned = euler_to_matrix(0.1, -0.2, 0.3)[:, 0]
    np.testing.assert_allclose(quat_to_matrix(q[0])[:, 0], F @ fwd_ned, atol=1e-12)


def test_u2d_reader(tmp_path):
    from tests.fixtures.nclt_raw import distortion, write_u2d

    p = tmp_path / "U2D_Cam1_6X4.txt"
    write_u2d(p, 6, 4)
    mu, mv = nclt.read_u2d(p)
    _, _, dr, dc = distortion(6, 4)
    assert mu.shape == (4, 6)
    np.testing.assert_allclose(mu, dc, atol=1e-5)
    np.testing.assert_allclose(mv, dr, atol=1e-5)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(RawDataError, match="U2D_Cam1_6X4.txt"):
        nclt.read_u2d(p)


def test_camera_directions_from_real_extrinsics(tmp_path):
    fx = write_nclt_raw(tmp_path / "raw", sessions=(), cams=())
    # bearing of the optical axis, CCW from body +x (y left): datasets.md gives them from +x toward right
    expect = {5: -0.7, 1: 71.5, 4: -72.8, 2: 143.3, 3: -144.8}
    for cam, bearing in expect.items():
        c = nclt.camera_calibration(cam, fx.raw / "cam_params", (40, 32), None, (40, 32))
        z = c.T_body_cam[:3, 2]
        assert np.degrees(np.arctan2(z[1], z[0])) == pytest.approx(bearing, abs=1.5)
        assert abs(z[2]) < 0.05  # horizontal
        assert c.T_body_cam[:3, 1] @ [0, 0, 1] < -0.99  # upright: image down = body down
        assert c.T_body_cam[2, 3] == pytest.approx(1.23, abs=0.01)  # Ladybug 1.23 m above the body origin
        # intrinsics after the clockwise rotation (stored 40 wide, 32 tall; no crop/resize here)
        K = fx.K[cam]
        np.testing.assert_allclose(c.K[:2, 2], [32 - 1 - K[1, 2], K[0, 2]])


# --------------------------------------------------------------------------------------------- end to end
def test_lidar_dot_projects_onto_image_dot(converted):
    fx, root = converted
    ds = read_dataset(root)
    n_checked = 0
    for s in SESSIONS:
        sess = ds[s]
        K = torch.tensor(sess.calibration.intrinsics())[None]
        T = torch.tensor(sess.calibration.extrinsics())[None]
        cams = sess.calibration.cameras
        for i in range(len(sess)):
            pts = torch.tensor(sess.load_scan(i)[:, :3])
            uv, depth, valid = project_points(pts, K, T, (cams[0].height, cams[0].width))
            for v, img in enumerate(sess.load_images(i)):
                dot = v  # the fixture's dot point for camera v is point v of the scan
                assert bool(valid[0, v, dot]), f"{s} frame {i} {cams[v].name}: dot point not in view"
                centroid = bright_centroid(img)
                err = np.linalg.norm(uv[0, v, dot].numpy() - centroid)
                assert err < 0.6, f"{s} frame {i} {cams[v].name}: projected {uv[0, v, dot]} vs dot {centroid}"
                n_checked += 1
    assert n_checked == 2 * 12 * 5


def test_frames_subsampling_regions_and_poses(converted):
    fx, root = converted
    ds = read_dataset(root)
    man = json.loads((Path(root) / "dataset.json").read_text())
    assert man["sessions"] == list(SESSIONS)
    for si, s in enumerate(SESSIONS):
        sess = ds[s]
        assert len(sess) == 12  # the 13th scan (0.05 m after the first) is subsampled away
        x_north = np.arange(12) * 2.0
        np.testing.assert_allclose(sess.positions[:, 0], x_north, atol=1e-6)
        np.testing.assert_allclose(sess.positions[:, 1], -(1.0 + 0.1 * si), atol=1e-6)  # y_map = -east
        np.testing.assert_allclose(sess.positions[:, 2], 0.2, atol=1e-6)  # z_map = -down
        heading = 0.3 + 0.05 * (sess.timestamps_us - sess.timestamps_us[0]) / 1e6
        np.testing.assert_allclose(sess.yaw, -heading, atol=2e-3)
        expect = ["test"] * 3 + ["buffer", "train", "train", "buffer", "val", "val", "val", "buffer", "train"]
        assert sess.regions.tolist() == expect
        # scans in our body frame: the NCLT (z-down) points with y and z negated
        t0 = int(sess.timestamps_us[0])
        raw_pts = fx.scans[s][t0]
        np.testing.assert_allclose(sess.load_scan(0)[:, :3], raw_pts[:, :3] * [1, -1, -1], atol=3e-3)
    rep = json.loads((Path(root) / "conversion_report.json").read_text())
    assert rep["counts"]["2012-02-04"]["written"] == 12


# --------------------------------------------------------------------------------------------- bad input
def test_missing_calibration_file_names_it(tmp_path):
    fx = write_nclt_raw(tmp_path / "raw", n_frames=2, sessions=("2012-02-04",))
    (fx.raw / "cam_params" / "K_cam3.csv").unlink()
    cfg = make_cfg(fx.raw, tmp_path / "out")
    cfg.sessions = ["2012-02-04"]
    with pytest.raises(RawDataError, match=r"K_cam3\.csv.*missing"):
        nclt.prepare_nclt(cfg, {})


def test_image_size_mismatch_names_the_image(tmp_path):
    import cv2

    fx = write_nclt_raw(tmp_path / "raw", n_frames=2, sessions=("2012-02-04",))
    t = sorted(fx.scans["2012-02-04"])[0]
    bad = fx.image_path("2012-02-04", 2, t)
    cv2.imwrite(str(bad), np.zeros((30, 40, 3), np.uint8))
    cfg = make_cfg(fx.raw, tmp_path / "out")
    cfg.sessions = ["2012-02-04"]
    with pytest.raises(CalibrationMismatchError, match=rf"{t}\.tiff.*40x30.*U2D_Cam2_40X32\.txt"):
        nclt.prepare_nclt(cfg, {})


def test_bad_frames_are_skipped_counted_and_reported(tmp_path, capsys):
    s = "2012-02-04"
    fx = write_nclt_raw(tmp_path / "raw", sessions=(s,))
    ts = sorted(fx.scans[s])
    # truncated scan, missing camera image, ground-truth gap and a NaN row
    p = fx.scan_path(s, ts[3])
    p.write_bytes(p.read_bytes()[:-3])
    fx.image_path(s, 4, ts[5]).unlink()
    gt_file = fx.raw / "ground_truth" / f"groundtruth_{s}.csv"
    lines = gt_file.read_text().splitlines()
    gt_t = np.array([int(line.split(",")[0]) for line in lines])
    gap = (gt_t > ts[7] - 150000) & (gt_t < ts[7] + 150000)  # 0.3 s hole around scan 7
    kept = [line for line, g in zip(lines, gap) if not g]
    kept.insert(5, f"{gt_t[4] + 1},nan,nan,nan,nan,nan,nan")
    gt_file.write_text("\n".join(kept) + "\n")
    cfg = make_cfg(fx.raw, tmp_path / "out")
    cfg.sessions = [s]
    root = nclt.prepare_nclt(cfg, {})
    out = capsys.readouterr().out
    rep = json.loads((root / "conversion_report.json").read_text())
    sk = rep["skipped"]
    assert sk[f"{s}: truncated velodyne_sync scan (size not a multiple of 8 bytes)"] == 1
    assert sk[f"{s}: missing Cam4 image within 5000 us"] == 1
    assert sk[f"{s}: ground-truth rows dropped (NaN or repeated timestamp)"] == 1
    assert sum(v for k, v in sk.items() if "no ground-truth pose" in k) == 1
    assert f"{ts[3]}.bin" in json.dumps(rep["examples"]) and f"{ts[3]}.bin" in out
    sess = read_dataset(root)[s]
    written = set(sess.timestamps_us.tolist())
    assert not written & {ts[3], ts[5], ts[7]}
    # strict mode raises on the first one, naming the file
    cfg.convert.strict = True
    with pytest.raises(RawDataError, match=rf"Cam4/{ts[5]}\.tiff: image is missing"):
        nclt.prepare_nclt(cfg, {"overwrite": True})
    fx.image_path(s, 4, ts[5]).write_bytes(fx.image_path(s, 4, ts[6]).read_bytes())  # only the bad scan is left
    with pytest.raises(RawDataError, match=rf"{ts[3]}\.bin: truncated"):
        nclt.prepare_nclt(cfg, {"overwrite": True})


def test_conversion_resumes_and_skips_written_frames(tmp_path):
    s = "2012-02-04"
    fx = write_nclt_raw(tmp_path / "raw", sessions=(s,), n_frames=4)
    cfg = make_cfg(fx.raw, tmp_path / "out")
    cfg.sessions = [s]
    root = nclt.prepare_nclt(cfg, {})
    sdir = root / s
    files = sorted((sdir / "images").rglob("*.png")) + sorted((sdir / "scans").glob("*.npy"))
    mtimes = {f: f.stat().st_mtime_ns for f in files}
    # simulate an interruption: marker gone, one frame's image missing
    (sdir / "COMPLETE").unlink()
    victim = sdir / "images" / "Cam3" / "000002.png"
    victim.unlink()
    root2 = nclt.prepare_nclt(cfg, {})
    rep = json.loads((root2 / "conversion_report.json").read_text())
    assert rep["counts"][s] == {"written": 1, "resumed": 3, "test": 3, "buffer": 1}
    assert victim.is_file() and (sdir / "COMPLETE").is_file()
    for f, m in mtimes.items():
        if f.parent.name != "Cam3" or f.name != "000002.png":
            if "000002" not in f.name:
                assert f.stat().st_mtime_ns == m, f"{f} was rewritten"
    assert not list(sdir.rglob("*.tmp"))
    # a complete session with the same parameters is kept as is
    root3 = nclt.prepare_nclt(cfg, {})
    assert "already complete" in " ".join(json.loads((root3 / "conversion_report.json").read_text())["notes"])
    assert len(read_dataset(root3)[s]) == 4


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_prepare_entry_point(tmp_path, workers):
    """`python -m bevpr.prepare data=nclt ...` as composed by Hydra (workers=2: a spawned process pool,
    slow on 2 cores because each worker imports torch)."""
    from bevpr.prepare import run_prepare

    fx = write_nclt_raw(tmp_path / "raw", sessions=("2012-02-04",), n_frames=4)
    overrides = [
        "data=nclt",
        f"data.raw_root={fx.raw}",
        f"data.root={tmp_path / 'out'}",
        "data.sessions=[2012-02-04]",
        "data.image_size=[16,21]",
        "data.regions.val.center=[16.0,1.0]",
        "data.convert.crop=[2,6,28,28]",
        "data.convert.u2d_name='U2D_Cam{cam}_40X32.txt'",
        f"options.workers={workers}",
    ]
    root = run_prepare(compose("prepare", *overrides))
    sess = read_dataset(root)["2012-02-04"]
    assert len(sess) == 4 and sess.calibration.camera_names == [f"Cam{c}" for c in range(1, 6)]
    assert sess.load_images(0)[0].shape == (16, 21, 3)


@pytest.mark.parametrize("name", ["nclt", "oxford"])
def test_data_configs_compose_with_train(name):
    cfg = compose_train(f"data={name}")
    d = OmegaConf.to_container(cfg.data, resolve=True)
    assert d["train_sessions"] == d["sessions"] and d["bev_range"] == 70.0
    assert d["val"]["database"] == d["test"]["database"] == d["sessions"][0]
    assert d["prepare"]["_target_"] == f"bevpr.data.{name}.prepare_{name}"


def test_auto_validation_centre_is_inside_the_training_area():
    from bevpr.data.raw_utils import RegionSpec, assign_regions, auto_val_center

    t = np.linspace(0, 1, 2000)
    xy = np.c_[1000 * t, 100 * np.sin(6 * t)]  # a 1 km route starting at the test centre
    spec = RegionSpec((0.0, 0.0), 220.0, 50.0, None, 75.0, 50.0)
    spec.val_center = auto_val_center(xy, spec)
    assert np.hypot(*spec.val_center) >= 220 + 50 + 75 + 50
    reg = assign_regions(xy, spec)
    assert (reg == "val").sum() > 100 and (reg == "train").sum() > 100 and (reg == "test").sum() > 100
    d_test = np.hypot(xy[:, 0], xy[:, 1])
    assert np.all(d_test[reg == "val"] > 270) and np.all(reg[d_test < 220] == "test")
    # every val frame is more than the val buffer away from every train frame
    v, tr = xy[reg == "val"], xy[reg == "train"]
    assert np.min(np.linalg.norm(v[:, None] - tr[None], axis=2)) >= 50 - 1.0
