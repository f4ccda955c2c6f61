"""A tiny synthetic dataset: prepared through the Hydra config, read back, cached, regenerated."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from bevpr.data.format import read_dataset, read_dataset_manifest
from bevpr.data.synthetic import dataset_dir, ensure_synthetic, prepare_synthetic, synthetic_config
from bevpr.data.synthetic import generate as gen
from bevpr.data.synthetic.generate import build_state, render_frame
from bevpr.prepare import run_prepare
from tests.fixtures.config import compose


def compose_prepare(tmp_path, *overrides):
    return compose(
        "prepare",
        "data=synthetic",
        f"data.root={tmp_path}",
        "data.world.size=tiny",
        "data.image_size=[24,48]",
        "data.world.lidar.beams=16",
        *overrides,
    )


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("syn")
    cfg = compose_prepare(tmp, "options.workers=2", "options.preview=true")
    root = Path(run_prepare(cfg))
    return cfg, root


def test_prepared_dataset_reads_back(tiny):
    cfg, root = tiny
    assert root.parent == Path(cfg.data.root) and root == dataset_dir(cfg.data)
    sessions = read_dataset(root)
    assert list(sessions) == ["db", "query"]
    for s in sessions.values():
        assert set(s.regions) == {"train", "val", "test", "buffer"}
        assert s.calibration.camera_names == ["front", "left", "back", "right"]
        assert s.calibration.T_body_lidar[2, 3] == pytest.approx(1.9)
        assert all(f.extras["reversed"] in ("0", "1") for f in s.frames)
        imgs = s.load_images(0)
        assert imgs[0].shape == (24, 48, 3)
        scan = s.load_scan(0)
        assert scan.dtype == np.float32 and scan.shape[1] == 4 and len(scan) > 500
        # body frame: the ground (z = 0) is the lowest surface, within the range noise
        assert scan[:, 2].min() > -0.15 and np.median(np.abs(scan[:, 2])) < 5
        assert np.allclose(s.positions[:, 2], 0.0)
    q = sessions["query"]
    assert 0.2 < np.mean([f.extras["reversed"] == "1" for f in q.frames]) < 0.6
    m = read_dataset_manifest(root)
    assert m["complete"] and set(m["regions"]) == {"train", "val", "test"}
    assert (root / "preview.png").is_file()


def test_files_equal_in_process_rendering(tiny):
    """Worker processes write exactly what a fresh in-process render gives (determinism)."""
    cfg, root = tiny
    state = build_state(synthetic_config(cfg.data))
    s = read_dataset(root, ["query"])["query"]
    i = len(s) // 2
    images, scan, rec = render_frame(state, "query", i)
    for img, cam in zip(s.load_images(i), s.calibration.camera_names):
        assert np.array_equal(img, images[cam])
    assert np.array_equal(s.load_scan(i), scan)
    assert rec["region"] == s.frames[i].region


def test_cache_reused_and_incomplete_regenerated(tiny, monkeypatch):
    cfg, root = tiny
    stamp = (root / "dataset.json").stat().st_mtime_ns
    assert ensure_synthetic(cfg.data, workers=1) == root
    assert (root / "dataset.json").stat().st_mtime_ns == stamp  # reused, not regenerated
    (root / "query" / "COMPLETE").unlink()  # an interrupted / damaged dataset is not complete
    assert not gen.is_complete(root)
    calls = []

    def fake_generate(cfg_, out, workers=1):  # stands in for the (tested above) rendering
        calls.append(out)
        assert out.parent == root.parent and out.name.startswith(f".{root.name}.tmp-")
        assert not gen.is_complete(out)
        shutil.copytree(root, out)
        (out / "query" / "COMPLETE").write_text("ok\n")
        return {}

    monkeypatch.setattr(gen, "generate", fake_generate)
    assert prepare_synthetic(cfg.data, {"workers": 1}) == root
    assert len(calls) == 1 and gen.is_complete(root)
    assert not list(root.parent.glob(".*.tmp-*"))

    def failing_generate(cfg_, out, workers=1):
        out.mkdir()
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "generate", failing_generate)
    with pytest.raises(KeyboardInterrupt):
        prepare_synthetic(cfg.data, {"workers": 1, "overwrite": True})
    assert gen.is_complete(root) and not list(root.parent.glob(".*.tmp-*"))


def test_overrides_change_the_cache_key(tmp_path):
    base = compose_prepare(tmp_path)
    keys = {dataset_dir(base.data)}
    for ov in (
        "data.seed=5",
        "data.rig=nclt_like",
        "data.image_size=[32,64]",
        "data.world.sessions.query.reversed_fraction=0.5",
    ):
        keys.add(dataset_dir(compose_prepare(tmp_path, ov).data))
    assert len(keys) == 5
    assert dataset_dir(compose_prepare(tmp_path / "other").data).parent == tmp_path / "other"
    with pytest.raises(ValueError, match="nclt_like"):
        prepare_synthetic(compose_prepare(tmp_path, "data.rig=pinhole9").data, {"workers": 1})
