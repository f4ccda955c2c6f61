"""Calibration check on a tiny synthetic world: projected LiDAR points fall on rendered structure, not sky."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from omegaconf import OmegaConf

synthetic = pytest.importorskip("bevpr.data.synthetic")

from bevpr.data import calibration_check  # noqa: E402
from bevpr.data.format import RigCalibration, read_dataset  # noqa: E402


def sky_like(px: np.ndarray) -> np.ndarray:
    """Clear blue sky of the default synthetic appearance (windows and asphalt are not this blue)."""
    px = px.astype(int)
    return (px[..., 2] - px[..., 0] > 40) & (px[..., 2] > 150)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from pathlib import Path

    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / "data" / "synthetic.yaml")
    cfg.root = str(tmp_path_factory.mktemp("synthetic"))
    cfg.image_size = [48, 96]
    cfg.world.size = "tiny"
    cfg.world.frame_spacing = 12.0
    cfg.world.sessions = {"db": cfg.world.sessions.db}
    root = synthetic.prepare_synthetic(cfg, {"workers": 1, "sessions": ["db"]})
    return root, read_dataset(root)["db"]


def _sky_fraction_of_hits(sess, frames):
    out = []
    for i in frames:
        _, proj = calibration_check.project_scan(sess, i)
        for img, (uv, _, _) in zip(sess.load_images(i), proj):
            p = np.rint(uv).astype(int)
            out.append((sky_like(img[p[:, 1], p[:, 0]]).mean(), sky_like(img).mean(), len(uv)))
    return np.array(out)


def test_projected_points_fall_on_structure_not_sky(world, tmp_path):
    root, sess = world
    frames = range(0, len(sess), max(1, len(sess) // 4))
    f = _sky_fraction_of_hits(sess, frames)
    assert np.all(f[:, 2] > 50), "too few LiDAR points in view"
    assert f[:, 1].mean() > 0.05, "the sky criterion finds no sky: has the synthetic appearance changed?"
    assert f[:, 0].max() < 0.03 and f[:, 0].mean() < 0.15 * f[:, 1].mean()
    # the same check catches a camera mounted upside down (a 180 deg roll about the optical axis)
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    cal = sess.calibration
    sess.calibration = RigCalibration(
        tuple(dataclasses.replace(c, T_body_cam=c.T_body_cam @ flip) for c in cal.cameras), cal.T_body_lidar
    )
    try:
        bad = _sky_fraction_of_hits(sess, frames)
    finally:
        sess.calibration = cal
    assert bad[:, 0].mean() > 0.1
    # and the command writes its overlays
    summary = calibration_check.check_dataset(root, tmp_path / "ov", frames=2)
    assert len(summary["sessions"]["db"]["overlays"]) == 2
