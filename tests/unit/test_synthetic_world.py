"""Synthetic town and sessions (no rendering): arc-length regions, sensor-footprint separation, query
counts, heading reversal, derived sessions, faults, config errors."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial import cKDTree

from bevpr.data.format import encode_image
from bevpr.data.synthetic.cache import dataset_key, synthetic_config
from bevpr.data.synthetic.generate import build_session, build_state, render_frame
from bevpr.data.synthetic.rigs import build_rig
from bevpr.data.synthetic.sessions import plan_trajectory, session_specs
from bevpr.data.synthetic.world import build_town, resolve_world_params, sensor_reach

CONF = "conf/data/synthetic.yaml"
REGIONS = ("train", "val", "test")


def data_cfg(**world) -> dict:
    d = OmegaConf.to_container(OmegaConf.load(CONF), resolve=False)
    d["root"] = "/nonexistent"
    d["world"].update(world)
    return d


@pytest.fixture(scope="module")
def default_world():
    cfg = synthetic_config(data_cfg())
    town = build_town(cfg["world"], cfg["seed"])
    rig = build_rig(cfg["rig"], cfg["image_size"], cfg["world"]["lidar"])
    sessions = {n: build_session(cfg, town, rig, n) for n in ("db", "query", "change")}
    return cfg, town, sessions


def test_region_labels_follow_arc_length_not_lateral_offset(default_world):
    cfg, town, _ = default_world
    w = cfg["world"]
    base = dict(w["sessions"]["query"], reversed_fraction=0.5)
    a = plan_trajectory(town, dict(base, lateral_offset_m=0.0, yaw_wobble_deg=0.0), w, np.random.default_rng(3))
    b = plan_trajectory(town, dict(base, lateral_offset_m=1.0), w, np.random.default_rng(4))
    lat = np.linalg.norm(a.xy[:, None] - b.xy[None], axis=2)
    ra, rb = town.region_of_s(a.s), town.region_of_s(b.s)
    # frames of the two sessions at the same place (within 0.3 m of arc length) carry the same label,
    # however far apart laterally; on the cut roads this failed with x-interval labels
    ds = np.abs(a.s[:, None] - b.s[None])
    ia, ib = np.nonzero(ds < 0.3)
    assert len(ia) > 500 and np.all(ra[ia] == rb[ib])
    assert lat[ia, ib].max() > 0.8  # really different lateral positions
    # a val/test query has a db frame of its own region within 2 m, and away from the region's two
    # ends (2 m of arc length) every db frame within 2 m is of its region: no exclusion by label
    db = plan_trajectory(town, w["sessions"]["db"], w, np.random.default_rng(5))
    rdb = town.region_of_s(db.s)
    tree = cKDTree(db.xy)
    for r in ("val", "test"):
        s0, s1 = town.region_s[r]
        for i in np.flatnonzero(rb == r):
            near = tree.query_ball_point(b.xy[i], 2.0)
            assert (rdb[near] == r).any(), (r, i)
            if s0 + 2 < b.s[i] < s1 - 2:
                assert np.all(rdb[near] == r), (r, i)


def _footprints(town, scenes, trajs, reach):
    """Per region, the set of static primitives (kind, centre) within sensor reach of a frame of that region."""
    xy = np.concatenate([t.xy for t in trajs])
    reg = np.concatenate([town.region_of_s(t.s) for t in trajs])
    trees = {r: cKDTree(xy[reg == r]) for r in REGIONS}
    out = {r: set() for r in REGIONS}
    for scene in scenes:
        for kind, tab in (("box", scene.boxes), ("cyl", scene.cylinders), ("ell", scene.ellipsoids)):
            c, rad = tab.bounds_xy()
            for r in REGIONS:
                d, _ = trees[r].query(c)
                out[r].update((kind, float(p[0]), float(p[1])) for p in c[d - rad <= reach])
    return out


def test_no_structure_within_reach_of_two_regions(default_world):
    cfg, town, sessions = default_world
    reach = sensor_reach(cfg["world"])
    assert reach == 90.0
    trajs = [s.traj for s in sessions.values()]
    fp = _footprints(town, [s.static for s in sessions.values()], trajs, reach)
    assert all(len(fp[r]) > 50 for r in REGIONS)
    for i, a in enumerate(REGIONS):
        for b in REGIONS[i + 1 :]:
            assert not fp[a] & fp[b], (a, b, len(fp[a] & fp[b]))
    # nor any ground texel: frames of two regions are more than twice the reach apart
    xy = np.concatenate([t.xy for t in trajs])
    reg = np.concatenate([town.region_of_s(t.s) for t in trajs])
    for i, a in enumerate(REGIONS):
        for b in REGIONS[i + 1 :]:
            d, _ = cKDTree(xy[reg == a]).query(xy[reg == b])
            assert d.min() > 2 * reach, (a, b, d.min())


def test_footprint_check_catches_a_short_buffer():
    """The footprint test can fail: a town with a 60 m buffer (the check in resolve_world_params bypassed)."""
    cfg = synthetic_config(data_cfg(size="tiny"))
    w = dict(cfg["world"], buffer_length=60.0)
    town = build_town(w, 0)
    db = plan_trajectory(town, w["sessions"]["db"], w, np.random.default_rng(0))
    fp = _footprints(town, [town], [db], sensor_reach(w))
    assert fp["train"] & fp["val"] and fp["val"] & fp["test"]
    with pytest.raises(ValueError, match=r"data.world.buffer_length=60.0 m is shorter than 188.0 m"):
        resolve_world_params(dict(data_cfg(size="tiny")["world"], buffer_length=60.0))


def test_default_world_query_counts_and_training_size(default_world):
    """>= 600 test and >= 200 val queries of `query` with a db frame of their region within 2 m, none
    without one; the training region keeps its 3 x 2 blocks."""
    cfg, town, sessions = default_world
    db, q = sessions["db"], sessions["query"]
    counts = {}
    for r in REGIONS:
        qi, di = q.frames_in(r), db.frames_in(r)
        d, _ = cKDTree(db.traj.xy[di]).query(q.traj.xy[qi])
        counts[r] = (int((d <= cfg.get("revisit_radius", 2.0)).sum()), len(qi))
    assert counts["test"][0] >= 600 and counts["test"][0] == counts["test"][1], counts
    assert counts["val"][0] >= 200 and counts["val"][0] == counts["val"][1], counts
    assert cfg["world"]["region_blocks"]["train"] == 3 and cfg["world"]["rows"] == 2
    assert 250 <= len(db.frames_in("train")) <= 300
    step = np.linalg.norm(np.diff(db.traj.xy, axis=0), axis=1)
    assert 0.5 <= np.median(step[step < 3]) <= 1.05  # frames every ~0.5-1 m


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.5])
def test_heading_reversed_fraction_as_configured(default_world, fraction):
    cfg, town, sessions = default_world
    w = cfg["world"]
    q = plan_trajectory(town, dict(w["sessions"]["query"], reversed_fraction=fraction), w, np.random.default_rng(5))
    rev = q.direction < 0
    assert abs(rev.mean() - fraction) < 0.07, rev.mean()
    db = sessions["db"].traj
    _, nn = cKDTree(db.xy).query(q.xy)
    dyaw = np.abs(np.angle(np.exp(1j * (q.yaw - db.yaw[nn]))))
    ok = np.linalg.norm(q.xy - db.xy[nn], axis=1) < 2.0
    if fraction > 0:
        assert np.median(dyaw[rev & ok]) > np.deg2rad(160)
    assert np.median(dyaw[~rev & ok]) < np.deg2rad(20)
    assert (sessions["query"].traj.direction < 0).mean() >= 0.3 and (db.direction < 0).mean() == 0.0


def test_derived_sessions_share_the_base_draws_and_change_only_their_settings(default_world):
    cfg, town, sessions = default_world
    specs = cfg["world"]["sessions"]
    held = [n for n in specs if specs[n]["random_stream"] == "query" and n != "query"]
    assert {"night", "fog", "change", "reversed", "rot1deg", "trans25cm", "sync50ms"} <= set(held)
    rig = build_rig(cfg["rig"], cfg["image_size"], cfg["world"]["lidar"])
    q, night, rev = sessions["query"], build_session(cfg, town, rig, "night"), build_session(cfg, town, rig, "reversed")
    assert np.array_equal(q.traj.xy, night.traj.xy) and len(q.static.boxes) == len(night.static.boxes)
    assert night.appearance.ego_light > 0 and night.appearance.ambient < q.appearance.ambient
    assert (rev.traj.direction < 0).all()
    ch = sessions["change"]  # heavy structural change: buildings replaced, every parked car resampled
    assert not np.array_equal(ch.static.boxes.lo[: len(town.boxes)], q.static.boxes.lo[: len(town.boxes)])
    assert ch.spec["season"] != q.spec["season"] and ch.spec["structure_change"] == 1.0


def _rot_angles(T_nom, T_bad):
    dR = np.einsum("vji,vjk->vik", T_nom[:, :3, :3], T_bad[:, :3, :3])
    return np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_faults_scale_with_magnitude_and_seed_draws_another_rig():
    def state(**faults):
        sessions = {"db": {}, "query": {}, "bad": {"base": "query", "faults": faults}}
        return build_state(tiny_cfg(0, sessions=sessions), ["db", "bad"])

    nominal = build_state(tiny_cfg(0), ["db"]).rig.extrinsics().astype(np.float64)
    a1 = _rot_angles(nominal, state(rot_sigma_deg=1.0).sessions["bad"].T_body_cam_render)
    a4 = _rot_angles(nominal, state(rot_sigma_deg=4.0).sessions["bad"].T_body_cam_render)
    a4s = _rot_angles(nominal, state(rot_sigma_deg=4.0, seed=1).sessions["bad"].T_body_cam_render)
    assert np.all(a1 > 0.05) and np.allclose(a4, 4 * a1, rtol=0.02)  # same draw, scaled
    assert not np.allclose(a4s, a4)  # another seed: another rig
    st = state(trans_sigma_m=0.25, time_offset_s=0.05, time_jitter_s=0.1)
    bad = st.sessions["bad"]
    assert np.allclose(bad.T_body_cam_render[:, :3, :3], nominal[:, :3, :3])
    assert 0.01 < np.abs(bad.T_body_cam_render[:, :3, 3] - nominal[:, :3, 3]).max() < 1.5
    jitter = bad.time_offsets - np.arange(4) * 0.05
    assert np.all(jitter != 0) and np.abs(jitter).max() < 0.5
    assert np.allclose(st.sessions["db"].T_body_cam_render, nominal) and np.all(st.sessions["db"].time_offsets == 0)
    tr = bad.traj
    i = len(tr.s) // 3
    xy, _ = tr.pose_at(i, 0.1)
    assert np.linalg.norm(xy - tr.xy[i]) == pytest.approx(tr.speed[i] * 0.1, rel=0.2)


def test_world_config_errors_and_sessions():
    with pytest.raises(ValueError, match="data.world.size"):
        resolve_world_params({"size": "huge"})
    with pytest.raises(ValueError, match="reversed_fraction"):
        session_specs({"sessions": {"q": {"reversed_fraction": 1.5}}})
    with pytest.raises(ValueError, match="unknown key"):
        session_specs({"sessions": {"q": {"reverse": 0.5}}})
    with pytest.raises(ValueError, match=r"sessions.n.base: unknown session 'qq'"):
        session_specs({"sessions": {"q": {}, "n": {"base": "qq"}}})
    with pytest.raises(ValueError, match="circular"):
        session_specs({"sessions": {"a": {"base": "b"}, "b": {"base": "a"}}})
    with pytest.raises(ValueError, match=r"faults: unknown key\(s\) \['rot_deg'\]"):
        session_specs({"sessions": {"q": {"faults": {"rot_deg": 1}}}})
    specs = session_specs({"sessions": {"db": {}, "query": {"reversed_fraction": 0.4}}, "extra_queries": 2})
    assert list(specs) == ["db", "query", "query2", "query3"]
    assert specs["query2"]["reversed_fraction"] == 0.4 and specs["query2"]["random_stream"] == "query2"
    d = session_specs({"sessions": {"q": {"appearance": {"brightness": 0.5, "ambient": 0.3}},
                                    "n": {"base": "q", "appearance": {"ambient": 0.1}}}})  # fmt: skip
    assert d["n"]["appearance"] == {"brightness": 0.5, "ambient": 0.1} and d["n"]["random_stream"] == "q"


def tiny_cfg(seed=0, **world):
    d = data_cfg(size="tiny", **world)
    d["seed"] = seed
    d["image_size"] = [24, 48]
    return synthetic_config(d)


def test_same_seed_identical_images_other_seed_different_world():
    a, b, c = (build_state(tiny_cfg(s), ["query"]) for s in (0, 0, 1))
    frames = a.sessions["query"].frames_in("val")[:2]
    for i in frames:
        ia, sa, _ = render_frame(a, "query", i)
        ib, sb, _ = render_frame(b, "query", i)
        for cam in ia:
            assert encode_image(ia[cam], ".png") == encode_image(ib[cam], ".png")
        assert np.array_equal(sa, sb)
    assert not np.array_equal(a.town.boxes.lo, c.town.boxes.lo)
    ic, _, _ = render_frame(c, "query", int(frames[-1]))
    assert any(not np.array_equal(ia[k], ic[k]) for k in ia)
    assert dataset_key(tiny_cfg(0)) == dataset_key(tiny_cfg(0)) != dataset_key(tiny_cfg(1))


@pytest.mark.parametrize("rig,cams", [("nclt_like", 5), ("oxford_like", 4)])
def test_other_rigs_render(rig, cams):
    d = data_cfg(size="tiny")
    d["rig"] = rig
    d["image_size"] = [16, 32]
    st = build_state(synthetic_config(d), ["db"])
    i = int(st.sessions["db"].frames_in("test")[0])
    images, scan, rec = render_frame(st, "db", i)
    assert len(images) == cams and all(im.shape == (16, 32, 3) for im in images.values())
    assert all(im.std() > 0 for im in images.values())  # not a blank view (e.g. a camera inside a car)
    assert rec["region"] == "test"
