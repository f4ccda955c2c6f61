"""Calibration check: overlays of converted fixtures put the LiDAR dot points on the drawn bright dots."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from bevpr.data import calibration_check, nclt, oxford
from bevpr.data.format import read_dataset
from bevpr.geometry.transforms import rot_z
from tests.fixtures import nclt_raw, oxford_raw


def _nclt(tmp: Path):
    fx = nclt_raw.write_nclt_raw(tmp / "raw", sessions=("2012-02-04",), n_frames=3)
    cfg = nclt_raw.make_cfg(fx.raw, tmp / "out")
    cfg.sessions = ["2012-02-04"]
    root = nclt.prepare_nclt(cfg, {})
    return root, {f"Cam{c}": c - 1 for c in range(1, 6)}


def _oxford(tmp: Path):
    fx = oxford_raw.write_oxford_raw(tmp / "raw", sessions=(oxford_raw.SESSIONS[0],), n_frames=3)
    root = oxford.prepare_oxford(oxford_raw.make_cfg(fx.raw, tmp / "out", sessions=(oxford_raw.SESSIONS[0],)), {})
    return root, fx.dot_index


@pytest.fixture(scope="module", params=["nclt", "oxford"])
def dataset(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(request.param)
    return (_nclt if request.param == "nclt" else _oxford)(tmp)


def _dot_on_bright(sess, i, dots):
    """Per camera: whether its dot point projects into view onto a bright pixel."""
    _, proj = calibration_check.project_scan(sess, i)
    ok = {}
    for c, img, (uv, _, idx) in zip(sess.calibration.cameras, sess.load_images(i), proj):
        g = img.astype(float).mean(axis=2)
        hit = np.flatnonzero(idx == dots[c.name])
        if len(hit) == 0:
            ok[c.name] = False
            continue
        u, v = np.rint(uv[hit[0]]).astype(int)
        ok[c.name] = g[v, u] > np.median(g) + 0.5 * (g.max() - np.median(g))
    return ok


def test_projected_dots_fall_on_bright_dots(dataset, tmp_path, capsys):
    root, dots = dataset
    out = tmp_path / "overlays"
    assert calibration_check.main([str(root), "--frames", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    ((name, s),) = summary["sessions"].items()
    assert len(s["overlays"]) == 2
    for p in s["overlays"]:
        img = cv2.imread(p)
        assert img is not None and img.shape[0] >= 160  # small images are enlarged for viewing
    assert all(v > 0 for v in s["fraction_of_points_in_view"].values())
    assert "points in view" in capsys.readouterr().out
    assert not list(out.rglob("*.tmp"))
    sess = read_dataset(root)[name]
    for i in range(len(sess)):
        assert all(_dot_on_bright(sess, i, dots).values())


def test_a_wrong_extrinsic_shows(dataset, tmp_path):
    """Turning one camera's extrinsic by 180 deg (a classic sign error) moves its dot off the bright dot."""
    import shutil

    root, dots = dataset
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    name = json.loads((bad / "dataset.json").read_text())["sessions"][0]
    cal_path = bad / name / "calibration.json"
    cal = json.loads(cal_path.read_text())
    T = np.array(cal["cameras"][0]["T_body_cam"])
    T[:3, :3] = rot_z(np.pi) @ T[:3, :3]
    T[:3, 3] = rot_z(np.pi)[:3, :3] @ T[:3, 3]
    cal["cameras"][0]["T_body_cam"] = T.tolist()
    cal_path.write_text(json.dumps(cal))
    sess = read_dataset(bad)[name]
    ok = _dot_on_bright(sess, 0, dots)
    first = sess.calibration.cameras[0].name
    assert not ok[first]
    assert all(v for k, v in ok.items() if k != first)


def test_draw_points_pixel_convention():
    img = np.zeros((4, 6, 3), np.uint8)
    out = calibration_check.draw_points(img, np.array([[2.0, 1.0]]), np.array([1.0]), radius=0)
    assert out[1, 2].sum() > 0 and out.sum() == out[1, 2].sum()
