"""Synthetic town and sessions: regions and buffers, revisits, heading reversal, determinism, faults."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial import cKDTree

from bevpr.data.format import encode_image
from bevpr.data.synthetic.generate import build_state, dataset_key, render_frame, synthetic_config
from bevpr.data.synthetic.sessions import plan_trajectory, session_specs
from bevpr.data.synthetic.world import build_town, resolve_world_params

CONF = "conf/data/synthetic.yaml"


def data_cfg(**world) -> dict:
    d = OmegaConf.to_container(OmegaConf.load(CONF), resolve=False)
    d["root"] = "/nonexistent"
    d["world"].update(world)
    return d


@pytest.fixture(scope="module")
def default_plan():
    cfg = synthetic_config(data_cfg())
    w = cfg["world"]
    town = build_town(w, cfg["seed"])
    trajs = {
        n: plan_trajectory(town, s, w, np.random.default_rng([0, k])) for k, (n, s) in enumerate(w["sessions"].items())
    }
    return cfg, town, trajs


def test_regions_are_disjoint_with_buffers(default_plan):
    cfg, town, trajs = default_plan
    buf = cfg["world"]["buffer_length"]
    xy = np.concatenate([t.xy for t in trajs.values()])
    reg = town.region_of(xy)
    assert set(reg) == {"train", "val", "test", "buffer"}
    names = ["train", "val", "test"]
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d, _ = cKDTree(xy[reg == a]).query(xy[reg == b])
            assert d.min() >= buf - 1e-6, (a, b, d.min())
    (a0, a1), (b0, b1), (c0, c1) = (town.regions[n] for n in names)
    assert a1 + buf <= b0 and b1 + buf <= c0


@pytest.mark.parametrize("size,min_queries", [("default", 36), ("tiny", 4)])
def test_every_region_has_revisits(size, min_queries):
    cfg = synthetic_config(data_cfg(size=size))
    w = cfg["world"]
    town = build_town(w, cfg["seed"])
    db = plan_trajectory(town, w["sessions"]["db"], w, np.random.default_rng(1))
    q = plan_trajectory(town, w["sessions"]["query"], w, np.random.default_rng(2))
    d, _ = cKDTree(db.xy).query(q.xy)
    reg = town.region_of(q.xy)
    for r in ("train", "val", "test"):
        n = int(((reg == r) & (d <= 2.0)).sum())
        assert n >= min_queries, (size, r, n)
    if size == "default":  # frames every ~0.5-1 m
        step = np.linalg.norm(np.diff(db.xy, axis=0), axis=1)
        step = step[step < 3]
        assert 0.5 <= np.median(step) <= 1.05


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.5])
def test_heading_reversed_fraction_as_configured(default_plan, fraction):
    cfg, town, _ = default_plan
    w = cfg["world"]
    spec = dict(w["sessions"]["query"], reversed_fraction=fraction)
    q = plan_trajectory(town, spec, w, np.random.default_rng(5))
    rev = q.direction < 0
    assert abs(rev.mean() - fraction) < 0.07, rev.mean()
    # reversed frames really face the other way: heading vs the route tangent at that place
    db = plan_trajectory(town, w["sessions"]["db"], w, np.random.default_rng(6))
    _, nn = cKDTree(db.xy).query(q.xy)
    dyaw = np.abs(np.angle(np.exp(1j * (q.yaw - db.yaw[nn]))))
    ok = np.linalg.norm(q.xy - db.xy[nn], axis=1) < 2.0
    if fraction > 0:
        assert np.median(dyaw[rev & ok]) > np.deg2rad(160)
    assert np.median(dyaw[~rev & ok]) < np.deg2rad(20)


def test_default_query_reverses_at_least_30_percent(default_plan):
    _, _, trajs = default_plan
    assert (trajs["query"].direction < 0).mean() >= 0.3
    assert (trajs["db"].direction < 0).mean() == 0.0


def test_world_config_errors_and_sessions():
    with pytest.raises(ValueError, match="data.world.size"):
        resolve_world_params({"size": "huge"})
    with pytest.raises(ValueError, match="reversed_fraction"):
        session_specs({"sessions": {"q": {"reversed_fraction": 1.5}}})
    with pytest.raises(ValueError, match="unknown key"):
        session_specs({"sessions": {"q": {"reverse": 0.5}}})
    specs = session_specs({"sessions": {"db": {}, "query": {"reversed_fraction": 0.4}}, "extra_queries": 2})
    assert list(specs) == ["db", "query", "query2", "query3"]
    assert specs["query2"]["reversed_fraction"] == 0.4


def tiny_cfg(seed=0, **world):
    d = data_cfg(size="tiny", **world)
    d["seed"] = seed
    d["image_size"] = [24, 48]
    return synthetic_config(d)


def test_same_seed_identical_images_other_seed_different_world():
    a, b, c = build_state(tiny_cfg(0)), build_state(tiny_cfg(0)), build_state(tiny_cfg(1))
    for i in (0, 7):
        ia, sa, _ = render_frame(a, "query", i)
        ib, sb, _ = render_frame(b, "query", i)
        for cam in ia:
            assert encode_image(ia[cam], ".png") == encode_image(ib[cam], ".png")
        assert np.array_equal(sa, sb)
    assert not np.array_equal(a.town.boxes.lo, c.town.boxes.lo)
    ic, _, _ = render_frame(c, "query", 7)
    assert any(not np.array_equal(ia[k], ic[k]) for k in ia)
    assert dataset_key(tiny_cfg(0)) == dataset_key(tiny_cfg(0)) != dataset_key(tiny_cfg(1))


def test_faults_extrinsics_and_time_offset():
    faults = {"rot_sigma_deg": 1.0, "trans_sigma_m": 0.02, "time_offset_s": 0.05}
    cfg = tiny_cfg(0, sessions={"db": {}, "query": {"faults": faults}})
    st = build_state(cfg)
    nominal = st.rig.extrinsics().astype(np.float64)
    assert np.allclose(st.sessions["db"].T_body_cam_render, nominal)
    bad = st.sessions["query"].T_body_cam_render
    dR = np.einsum("vji,vjk->vik", nominal[:, :3, :3], bad[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.all(ang > 0.05) and np.all(ang < 6)
    assert np.allclose(st.sessions["query"].time_offsets, [0.0, 0.05, 0.1, 0.15])
    tr = st.sessions["query"].traj
    i = len(tr.s) // 2
    xy, _ = tr.pose_at(i, 0.1)
    moved = np.linalg.norm(xy - tr.xy[i])
    assert moved == pytest.approx(tr.speed[i] * 0.1, rel=0.2)


@pytest.mark.parametrize("rig,cams", [("nclt_like", 5), ("oxford_like", 4)])
def test_other_rigs_render(rig, cams):
    d = data_cfg(size="tiny")
    d["rig"] = rig
    d["image_size"] = [16, 32]
    st = build_state(synthetic_config(d))
    images, scan, rec = render_frame(st, "db", 3)
    assert len(images) == cams and all(im.shape == (16, 32, 3) for im in images.values())
    assert all(im.std() > 0 for im in images.values())  # not a blank view (e.g. a camera inside a car)
    assert rec["region"] in ("train", "val", "test", "buffer")
