"""A tiny synthetic dataset: prepared through the Hydra config, read back, cached per session and
region, rendered lazily, keyed by code and settings, safe under races and interruptions."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from bevpr.data.format import read_dataset, read_dataset_manifest
from bevpr.data.synthetic import cache as cache_mod
from bevpr.data.synthetic import dataset_dir, dataset_key, ensure_synthetic, session_key, store, synthetic_config
from bevpr.data.synthetic import workers as gen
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


def units_on_disk(root: Path) -> set[tuple[str, str]]:
    """(session, region) units rendered under a dataset root's world directory."""
    world = root.parents[1]
    return {(p.parent.name.rsplit("-", 1)[0], p.name) for p in world.glob("sessions/*/*") if (p / "COMPLETE").is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("syn")
    cfg = compose_prepare(tmp, "options.workers=2", "options.preview=true")
    root = Path(run_prepare(cfg))
    return cfg, root


def test_prepared_dataset_reads_back_without_buffer_frames(tiny):
    cfg, root = tiny
    assert root == dataset_dir(cfg.data) and root.parents[2] == Path(cfg.data.root)
    sessions = read_dataset(root)
    assert list(sessions) == ["db", "query"]  # only what the config trains / evaluates on
    st = build_state(synthetic_config(cfg.data), ["db", "query"])
    for name, s in sessions.items():
        assert set(s.regions) == {"train", "val", "test"}  # buffer frames are not rendered
        expected = np.flatnonzero(st.sessions[name].regions != "buffer")
        assert [f.frame_id for f in s.frames] == expected.tolist()
        assert s.calibration.camera_names == ["front", "left", "back", "right"]
        assert s.calibration.T_body_lidar[2, 3] == pytest.approx(1.9)
        imgs = s.load_images(0)
        assert imgs[0].shape == (24, 48, 3)
        scan = s.load_scan(0)
        assert scan.dtype == np.float32 and scan.shape[1] == 4 and len(scan) > 300
        assert scan[:, 2].min() > -0.15 and np.median(np.abs(scan[:, 2])) < 5  # body frame: ground at z = 0
        assert np.allclose(s.positions[:, 2], 0.0)
    m = read_dataset_manifest(root)
    assert m["complete"] and m["key"] == dataset_key(synthetic_config(cfg.data))
    assert (
        set(m["regions"]) == {"train", "val", "test"}
        and m["frames"]["db"]["test"] == (sessions["db"].regions == "test").sum()
    )
    assert (root / "preview.png").is_file()


def test_files_equal_in_process_rendering(tiny):
    """Worker processes write exactly what a fresh in-process render gives (determinism)."""
    cfg, root = tiny
    state = build_state(synthetic_config(cfg.data), ["query"])
    s = read_dataset(root, ["query"])["query"]
    i = len(s) // 2
    images, scan, rec = render_frame(state, "query", s.frames[i].frame_id)
    for img, cam in zip(s.load_images(i), s.calibration.camera_names):
        assert np.array_equal(img, images[cam])
    assert np.array_equal(s.load_scan(i), scan)
    assert rec["region"] == s.frames[i].region


def test_session_keys_are_independent(tmp_path):
    base = synthetic_config(compose_prepare(tmp_path).data)
    more = synthetic_config(compose_prepare(tmp_path, "+data.world.sessions.dusk={base: query}").data)
    changed = synthetic_config(compose_prepare(tmp_path, "data.world.sessions.night.appearance.ambient=0.2").data)
    names = [n for n in base["world"]["sessions"]]
    keys = {n: session_key(base, n) for n in names}
    assert len(set(keys.values())) == len(names)
    assert dataset_key(more) == dataset_key(base) and all(session_key(more, n) == keys[n] for n in names)
    assert dataset_key(changed) == dataset_key(base)
    assert [n for n in names if session_key(changed, n) != keys[n]] == ["night"]
    # changing query changes query and the sessions derived from it, never db
    q = synthetic_config(compose_prepare(tmp_path, "data.world.sessions.query.reversed_fraction=0.5").data)
    diff = {n for n in names if session_key(q, n) != keys[n]}
    assert "query" in diff and "night" in diff and "db" not in diff
    for ov in ("data.seed=5", "data.rig=nclt_like", "data.image_size=[32,64]", "data.world.block=20"):
        assert dataset_key(synthetic_config(compose_prepare(tmp_path, ov).data)) != dataset_key(base), ov


def test_generator_code_is_in_the_key(tmp_path, monkeypatch):
    base = synthetic_config(compose_prepare(tmp_path).data)
    src = "def f(x):\n    '''doc'''\n    return x + 1  # comment\n"
    same = "def f(x):\n    '''other doc'''\n\n    return x + 1\n"
    other = "def f(x):\n    return x + 2\n"
    p = tmp_path / "m.py"
    codes = []
    for text in (src, same, other):
        p.write_text(text)
        codes.append(cache_mod._code_of(p))
    assert codes[0] == codes[1] != codes[2]  # docstrings, comments, blank lines do not count; code does
    monkeypatch.setattr(cache_mod, "generator_fingerprint", lambda: "0" * 12)
    assert dataset_key(synthetic_config(compose_prepare(tmp_path).data)) != dataset_key(base)
    assert "bevpr.geometry.transforms:matrix_to_quat" in cache_mod.FINGERPRINT_FUNCTIONS
    assert any(f.endswith("synthetic/render.py") for f in cache_mod.FINGERPRINT_FILES)
    assert not any(f.endswith(("store.py", "workers.py")) for f in cache_mod.FINGERPRINT_FILES)  # scheduling only


def test_lazy_rendering_of_requested_sessions_and_regions(tiny, monkeypatch):
    cfg, root = tiny
    before = units_on_disk(root)
    assert before == {(n, r) for n in ("db", "query") for r in ("train", "val", "test")}
    calls = []
    real = gen.render_units

    def counting(cfg_, units, workers=1, on_done=None):
        calls.append(sorted(units))
        return real(cfg_, units, workers=1, on_done=on_done)

    monkeypatch.setattr(gen, "render_units", counting)
    view = ensure_synthetic(cfg.data, sessions=["db", "night", "rot2deg"], regions=["test"])
    assert calls == [[("night", "test"), ("rot2deg", "test")]]  # db/test was there already
    s = read_dataset(view)
    assert list(s) == ["db", "night", "rot2deg"] and all(set(v.regions) == {"test"} for v in s.values())
    assert units_on_disk(root) == before | {("night", "test"), ("rot2deg", "test")}
    # night is query frame by frame (same route and noise draws), darker
    q = read_dataset(root, ["query"])["query"]
    j = [k for k, f in enumerate(q.frames) if f.region == "test"][0]
    assert q.frames[j].position == s["night"].frames[0].position
    assert s["night"].load_images(0)[0].mean() < 0.7 * q.load_images(j)[0].mean()
    assert ensure_synthetic(cfg.data, sessions=["db", "night", "rot2deg"], regions=["test"]) == view
    assert len(calls) == 1  # cached


def test_other_town_and_rig_render_only_the_test_region(tmp_path):
    cfg = compose_prepare(tmp_path, "data.seed=7", "data.rig=nclt_like", "data.world.lidar.azimuth_resolution_deg=4")
    view = ensure_synthetic(cfg.data, sessions=["db", "query"], regions=["test"], workers=1)
    assert units_on_disk(view) == {("db", "test"), ("query", "test")}
    s = read_dataset(view)
    assert s["query"].calibration.camera_names == ["cam1", "cam2", "cam3", "cam4", "cam5"]


def test_unknown_session_is_a_clear_error(tmp_path):
    cfg = compose_prepare(tmp_path, "data.test.queries=[query,nigth]")
    with pytest.raises(
        ValueError, match=r"unknown synthetic session 'nigth' \(in data.test.queries\).*data.world.sessions.*'night'"
    ):
        ensure_synthetic(cfg.data)
    with pytest.raises(ValueError, match="known sessions"):
        ensure_synthetic(compose_prepare(tmp_path).data, sessions=["db", "fogg"])
    with pytest.raises(ValueError, match="unknown region"):
        ensure_synthetic(compose_prepare(tmp_path).data, sessions=["db"], regions=["tset"])
    with pytest.raises(ValueError, match="nclt_like"):
        ensure_synthetic(compose_prepare(tmp_path, "data.rig=pinhole9").data)
    assert not list(Path(tmp_path).rglob("COMPLETE"))  # nothing rendered


def test_interrupted_render_leaves_nothing_complete_and_races_render_once(tiny, monkeypatch):
    cfg, root = tiny
    world = root.parents[1]

    def failing(cfg_, units, workers=1, on_done=None):
        for d in units.values():
            (d / "images").mkdir(parents=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "render_units", failing)
    with pytest.raises(KeyboardInterrupt):
        ensure_synthetic(cfg.data, sessions=["fog"], regions=["val"])
    assert ("fog", "val") not in units_on_disk(root) and not list(world.rglob("*.tmp-*"))
    dead = world / "sessions" / f"fog-{session_key(synthetic_config(cfg.data), 'fog')}" / ".val.tmp-1-dead"
    (dead / "images").mkdir(parents=True)  # left by a killed run
    # a damaged unit (no COMPLETE marker) is rendered again; two racing callers render it once
    unit = next(world.glob("sessions/query-*/val"))
    (unit / "COMPLETE").unlink()
    assert not store.is_complete(root)  # a view is complete only while its units are
    monkeypatch.undo()
    real, calls = gen.render_units, []

    def slow(cfg_, units, workers=1, on_done=None):
        calls.append(sorted(units))
        threading.Event().wait(0.5)  # the other caller arrives while this one renders
        return real(cfg_, units, workers=1, on_done=on_done)

    monkeypatch.setattr(gen, "render_units", slow)
    out = []
    threads = [threading.Thread(target=lambda: out.append(ensure_synthetic(cfg.data, workers=1))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert calls == [[("query", "val")]] and len(set(out)) == 1 and store.is_complete(out[0])
    monkeypatch.undo()
    ensure_synthetic(cfg.data, sessions=["fog"], regions=["val"], workers=1)  # clears the dead run's temp dir
    assert (unit / "COMPLETE").is_file() and not list(world.rglob("*.tmp-*"))
