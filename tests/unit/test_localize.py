"""bevpr.localize: checkpoint loading, map building, self-localization, heading sign, map io, refusals.

A tiny vanilla-BEV model whose layers keep exact 90-degree equivariance (1x1 height compression,
no refinement convs, DFT aggregation) is built from the composed train config and saved in the
training module's checkpoint format; the map is built from the tiny synthetic world.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import bevpr  # noqa: F401
from bevpr.data.augment import rotate_body_frame
from bevpr.data.synthetic import ensure_synthetic
from bevpr.localize import (
    CheckpointError,
    LocalizationMap,
    LocalizeError,
    Localizer,
    MapMismatchError,
    errors,
    load_checkpoint,
    run_localization,
    summarize,
    wrap_to_pi,
)

CONF = str(Path(__file__).resolve().parents[2] / "conf")
S = 32  # sectors: 90 deg = 8 sectors exactly
TINY_WORLD = [
    "data.world.size=tiny",
    "data.image_size=[16,32]",
    "data.world.lidar.beams=8",
    "data.world.lidar.azimuth_resolution_deg=6.0",
]
EQUIVARIANT_VANILLA = [
    "encoder=vanilla",
    "encoder.grid_size=16",
    "encoder.num_heights=4",
    "encoder.compress_kernel=1",
    "encoder.num_refine=0",
    "aggregator=dft",
    "aggregator.crop=8",
]

# a small panorama + late-fusion (range image) model, shared by the fusion localization and export tests
LATE_FUSION = [
    "encoder=panorama",
    "encoder.out_channels=16",
    "datamodule.panorama_size=[16,64]",
    "fusion=late",
    "fusion.branch_dim=8",
    "fusion.range_image.rows=8",
    "fusion.range_image.cols=64",
    "fusion.range_image.channels=[8,8]",
]


def train_cfg(data_root, *overrides):
    over = [
        "backbone=tiny",
        "model.bev_channels=8",
        "model.num_rings=12",
        f"model.num_sectors={S}",
        f"data.root={data_root}",
        f"paths.output_dir={data_root}/run",
        *TINY_WORLD,
        *overrides,
    ]
    with initialize_config_dir(CONF, version_base="1.3"):
        return compose("train", overrides=over)


def save_checkpoint(cfg, path, seed=0):
    """A checkpoint in the training module's format (what Lightning's ModelCheckpoint writes)."""
    from bevpr.training.module import PlaceRecognitionModule

    torch.manual_seed(seed)
    module = PlaceRecognitionModule(cfg)
    torch.save(
        {
            "epoch": 0,
            "global_step": 0,
            "pytorch-lightning_version": "2",
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
        },
        path,
    )
    return path


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    root = tmp_path_factory.getbasetemp() / "localize_world"
    cfg = train_cfg(root)
    return ensure_synthetic(cfg.data, workers=2)


@pytest.fixture(scope="module")
def ckpt(world, tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpt")
    return save_checkpoint(train_cfg(world.parent, *EQUIVARIANT_VANILLA), d / "best.ckpt")


@pytest.fixture(scope="module")
def loc(ckpt, world):
    lz = Localizer.from_checkpoint(ckpt)
    lz.build_map(world, "db", region="test", polar="store", batch_size=8)
    return lz


# ------------------------------------------------------------------------------------------------ checkpoint
def test_checkpoint_is_the_training_format(ckpt):
    from bevpr.training.module import PlaceRecognitionModule

    module = PlaceRecognitionModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    lz = Localizer.from_checkpoint(ckpt)
    a, b = module.model.state_dict(), lz.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not lz.model.training and lz.is_bev


def test_checkpoint_errors_name_the_path_and_what_was_expected(tmp_path):
    missing = tmp_path / "nope.ckpt"
    with pytest.raises(CheckpointError, match=r"nope\.ckpt: no such file; expected a bevpr training checkpoint"):
        Localizer.from_checkpoint(missing)
    other = tmp_path / "other.ckpt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match=r"other\.ckpt: is not a bevpr checkpoint.*'hyper_parameters' -> 'cfg'"):
        load_checkpoint(other)
    text = tmp_path / "notes.ckpt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match=r"notes\.ckpt: cannot be read as a torch checkpoint"):
        load_checkpoint(text)
    with pytest.raises(CheckpointError, match="a folder without checkpoints/best.ckpt"):
        load_checkpoint(tmp_path)


def test_loader_needs_no_pretrained_weights_file(world, tmp_path):
    """A model trained from pretrained weights (backbone.pretrained=true) is rebuilt from the checkpoint
    alone: building its config directly needs the weights file, the loader does not."""
    from omegaconf import OmegaConf

    from bevpr.inference import load_place_model
    from bevpr.models.build import build_place_model

    cfg = train_cfg(world.parent, *EQUIVARIANT_VANILLA)
    p = save_checkpoint(cfg, tmp_path / "pre.ckpt")
    ck = torch.load(p, weights_only=False)
    ck["hyper_parameters"]["cfg"]["backbone"].update(pretrained=True, weights_path=str(tmp_path / "gone.pth"))
    torch.save(ck, p)
    with pytest.raises(Exception, match="pretrained"):  # hydra wraps the backbone's error
        build_place_model(OmegaConf.create(ck["hyper_parameters"]["cfg"]))
    loaded = load_place_model(p)
    assert loaded.path == p and loaded.cfg["backbone"]["pretrained"] is True and not loaded.model.training
    ref = {k[len("model.") :]: v for k, v in ck["state_dict"].items() if k.startswith("model.")}
    assert all(torch.equal(v, ref[k]) for k, v in loaded.model.state_dict().items())


def test_truncated_checkpoint_is_a_clear_error(ckpt, tmp_path):
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(Path(ckpt).read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"cut\.ckpt: cannot be read as a torch checkpoint \(truncated"):
        Localizer.from_checkpoint(cut)


# ------------------------------------------------------------------------------------------------ map
def test_database_frames_localize_to_themselves(loc):
    m = loc.map
    n = int((loc.dataset(m.dataset_root, "db").split.sessions[0].regions == "test").sum())
    assert n >= 6 and len(m) == n and m.descriptors.shape == (n, 64) and m.polar.dtype == np.float16
    assert m.polar.shape[1:] == (8, 12, S)
    ds = loc.dataset(m.dataset_root, "db", "test")
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    res = loc.localize(batch, top_k=3)
    assert len(res) == n
    for i, r in enumerate(res):
        assert r.db_indices[0] == i and r.db_frame_ids[0] == m.frame_ids[i]
        assert r.distances[0] < 1e-3 and r.distances[1] > r.distances[0]
        # metric pose from the (float16, PCA-projected) map BEV of the same frame: the frame's own pose
        assert np.hypot(r.position[0] - m.positions[i, 0], r.position[1] - m.positions[i, 1]) < 0.01
        assert abs(math.degrees(r.relative_yaw)) < 0.05 and abs(math.degrees(wrap_to_pi(r.heading - m.yaws[i]))) < 0.05
        assert (
            r.map_rank == 0 and r.candidates["peak"][0] > 0.99 and r.candidates["peak"][0] == r.candidates["peak"].max()
        )
    # a single sample (no batch dimension) works the same
    one = loc.localize(ds[3], top_k=1)
    assert len(one) == 1 and one[0].db_indices[0] == 3


@pytest.mark.parametrize("d_deg", [90.0, -90.0, 180.0])
def test_heading_of_a_yawed_rig(loc, d_deg):
    """T_body_cam <- R_z(d) T_body_cam (random-yaw augmentation): the frame's yaw becomes yaw - d
    (docs/design.md); the localizer reports that heading (db yaw + relative yaw of the query rig)."""
    m = loc.map
    ds = loc.dataset(m.dataset_root, "db", "test")
    d = math.radians(d_deg)
    for i in (0, 5):
        s = ds[i]
        T, new_yaw, _, _ = rotate_body_frame(d, s["T_body_cam"].numpy(), float(m.yaws[i]))
        s["T_body_cam"] = torch.from_numpy(T)
        r = loc.localize(s, top_k=2)[0]
        assert r.db_indices[0] == i and r.distances[0] < 1e-3  # DFT: exactly invariant to quarter turns
        assert abs(math.degrees(wrap_to_pi(r.relative_yaw + d))) < 360.0 / S  # query rig yawed by -d vs the map
        assert abs(math.degrees(wrap_to_pi(r.heading - new_yaw))) < 360.0 / S


def test_map_save_load_round_trip(loc, ckpt, tmp_path):
    m = loc.map
    ds = loc.dataset(m.dataset_root, "query", "test")
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    before = loc.localize(batch, top_k=4)
    path = loc.save_map(tmp_path / "map")
    assert (path / "map.json").is_file() and len(list(path.glob("places-*.npz"))) == 1
    other = Localizer.from_checkpoint(ckpt)
    other.load_map(path)
    after = other.localize(batch, top_k=4)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a.db_indices, b.db_indices)
        np.testing.assert_array_equal(a.distances, b.distances)
        assert a.position == b.position and a.heading == b.heading
    # a map without its polar BEVs recomputes the top-1's from the dataset: same answers
    other.build_map(m.dataset_root, "db", region="test", polar="recompute")
    assert other.map.polar is None
    again = other.localize(batch, top_k=4)
    for a, b in zip(before, again):
        np.testing.assert_array_equal(a.db_indices, b.db_indices)
        assert abs(math.degrees(wrap_to_pi(a.heading - b.heading))) < 0.5
    # a corrupt npz is detected
    next(path.glob("places-*.npz")).write_bytes(b"garbage")
    with pytest.raises(LocalizeError, match="does not match map.json"):
        LocalizationMap.load(path)


def test_map_of_another_model_is_refused(loc, world, tmp_path):
    path = loc.save_map(tmp_path / "map")
    reseeded = Localizer.from_checkpoint(
        save_checkpoint(train_cfg(world.parent, *EQUIVARIANT_VANILLA), tmp_path / "seed1.ckpt", seed=1)
    )
    with pytest.raises(MapMismatchError, match=r"different model.*weights_hash"):
        reseeded.load_map(path)
    wider = Localizer.from_checkpoint(
        save_checkpoint(train_cfg(world.parent, *EQUIVARIANT_VANILLA, "aggregator.crop=4"), tmp_path / "crop4.ckpt")
    )
    with pytest.raises(MapMismatchError, match=r"config_hash.*descriptor_dim: map 64 vs model 16"):
        wider.load_map(path)


def test_panorama_model_gives_no_heading(world, tmp_path):
    cfg = train_cfg(world.parent, "encoder=panorama", "encoder.out_channels=16", "datamodule.panorama_size=[16,64]")
    lz = Localizer.from_checkpoint(save_checkpoint(cfg, tmp_path / "pano.ckpt"))
    m = lz.build_map(world, "db", region="test")
    assert m.polar is None and m.descriptors.shape[1] == 16 and len(m) >= 6
    ds = lz.dataset(world, "db", "test")
    r = lz.localize(ds[2])[0]
    assert r.db_indices[0] == 2 and r.heading is None and r.relative_yaw is None


def test_errors_and_summary_by_hand():
    from bevpr.localize import LocalizationResult

    def res(x, y, h):
        return LocalizationResult(np.array([0]), np.array([0]), np.array([0.0]), (x, y), h, None, 0.0)

    rs = [res(1.0, 0.0, math.radians(170)), res(0.0, 3.0, None), res(0.0, 0.0, math.radians(-5))]
    pe, he = errors(rs, np.zeros((3, 2)), np.array([math.radians(-170), 0.0, 0.0]))
    np.testing.assert_allclose(pe, [1.0, 3.0, 0.0])
    np.testing.assert_allclose(he[[0, 2]], [20.0, 5.0], atol=1e-9)
    assert np.isnan(he[1])
    s = summarize(pe, he, 2.0)
    assert s["median_position_error_m"] == 1.0 and s["share_within_2m"] == pytest.approx(2 / 3)
    assert s["median_heading_error_deg"] == pytest.approx(12.5)


def test_cli_config_writes_outputs_and_reuses_the_map(ckpt, world, tmp_path, capsys):
    import json

    over = [
        f"checkpoint={ckpt}",
        f"map.root={world}",
        "map.session=db",
        "map.region=test",
        "query.session=query",
        "query.region=test",
        f"map.path={tmp_path / 'map'}",
        f"output_dir={tmp_path / 'out'}",
        "top_k=3",
        "confidence.calibrate_region=val",
    ]
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("localize", overrides=over)
        cfg_hmm = compose("localize", overrides=[*over, "sequence=hmm", f"output_dir={tmp_path / 'hmm'}"])
    try:
        s1 = run_localization(cfg)
    except LocalizeError as e:  # a random-weight model on a tiny world may localize every val query or none
        assert "both successes and failures" in str(e)
        with initialize_config_dir(CONF, version_base="1.3"):
            cfg = compose("localize", overrides=over[:-1])
            cfg_hmm = compose("localize", overrides=[*over[:-1], "sequence=hmm", f"output_dir={tmp_path / 'hmm'}"])
        s1 = run_localization(cfg)
    out = capsys.readouterr().out
    assert "median position error" in out and "within 2m" in out
    rows = (tmp_path / "out" / "localize.csv").read_text().splitlines()
    assert rows[0].startswith("query_id,session,frame_id,timestamp_us,gt_x,gt_y,gt_yaw_deg,top_k_db_frame_ids")
    assert "confidence" in rows[0] and "pose_ms" in rows[0]
    assert len(rows) == 1 + s1["queries"] and s1["queries"] >= 6
    assert not s1["map_reused"] and (tmp_path / "map" / "map.json").is_file()
    js = json.loads((tmp_path / "out" / "localize.json").read_text())
    q0 = js["queries"][0]
    assert len(js["queries"]) == s1["queries"] and len(q0["top_k"]) == 3 and "peak" in q0["top_k"][0]
    assert set(q0["timings_ms"]) == {"descriptor", "retrieval", "pose"} and q0["timings_ms"]["pose"] > 0
    assert (tmp_path / "out" / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if "confidence" in s1:
        assert (tmp_path / "out" / "precision_recall.csv").is_file() and (
            tmp_path / "out" / "confidence.json"
        ).is_file()
        assert 0.0 <= q0["confidence"] <= 1.0 and set(s1["confidence"]["share_at_precision"]) == {"0.9", "0.95", "0.99"}
    s2 = run_localization(cfg)
    assert s2["map_reused"] and s2["median_position_error_m"] == s1["median_position_error_m"]
    assert 0.0 <= s1["share_within_2m"] <= 1.0 and np.isfinite(s1["median_heading_error_deg"])
    s3 = run_localization(cfg_hmm)
    assert s3["sequence"]["window"] == 3 and s3["queries"] == s1["queries"]


@pytest.mark.parametrize(
    "overrides",
    [
        [
            *EQUIVARIANT_VANILLA,
            "fusion=lidar",
            "lidar.hidden_channels=8",
            "lidar.point_channels=[8,8]",
            "data.max_points=1024",
        ],
        LATE_FUSION,
    ],
    ids=["middle_fusion", "late_fusion"],
)
def test_fusion_models_load_scans_and_localize(world, tmp_path, overrides):
    lz = Localizer.from_checkpoint(save_checkpoint(train_cfg(world.parent, *overrides), tmp_path / "f.ckpt"))
    assert lz.needs_lidar
    m = lz.build_map(world, "db", region="test")
    assert m.descriptors.shape[1] == lz.descriptor_dim()
    r = lz.localize(lz.dataset(world, "db", "test")[1])[0]
    assert r.db_indices[0] == 1 and r.distances[0] < 1e-3
    assert (r.heading is None) == (not lz.is_bev)


# ------------------------------------------------------------------------------------------------ forward, export
def test_embed_outputs_equal_the_model_forward(loc):
    from bevpr.inference.forward import embed_outputs

    ds = loc.dataset(loc.map.dataset_root, "query", "test")
    batch = torch.utils.data.default_collate([ds[i] for i in range(3)])
    with torch.inference_mode():
        a, b = loc.model(batch), embed_outputs(loc.model, batch)
        bev = loc.model.bev(batch)
    assert torch.equal(a["descriptor"], b["descriptor"]) and torch.equal(a["polar_bev"], b["polar_bev"])
    assert torch.equal(b["bev"], bev) and b["bev"].shape[-2:] == (16, 16)


@pytest.mark.parametrize("encoder", ["vanilla", "deformable"])
def test_torchscript_export_matches_eager(world, tmp_path, encoder):
    """Traced on one batch, the exported module gives the eager descriptors and BEVs on another."""
    from bevpr.inference.export import export_torchscript, load_exported

    over = (
        EQUIVARIANT_VANILLA
        if encoder == "vanilla"
        else ["encoder=deformable", "encoder.grid_size=8", "encoder.num_layers=1", "aggregator.crop=8"]
    )
    lz = Localizer.from_checkpoint(save_checkpoint(train_cfg(world.parent, *over), tmp_path / "m.ckpt"))
    ds = lz.dataset(world, "query", "test")
    first = torch.utils.data.default_collate([ds[i] for i in range(2)])
    other = torch.utils.data.default_collate([ds[i] for i in range(2, 5)])
    path = export_torchscript(lz.model, first, tmp_path / "model.pt")
    exported = load_exported(path)
    with torch.inference_mode():
        eager = lz.embed(other, want_bev=True)
        d, polar, bev = exported(*(other[k] for k in ("images", "intrinsics", "T_body_cam", "image_valid")))
    torch.testing.assert_close(d, eager["descriptor"], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(polar, eager["polar_bev"], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(bev, eager["bev"], atol=1e-5, rtol=1e-4)
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(LocalizeError, match=r"junk\.pt: cannot be loaded as TorchScript"):
        load_exported(tmp_path / "junk.pt")


@pytest.mark.parametrize(
    "overrides",
    [
        [*EQUIVARIANT_VANILLA, "fusion=lidar", "lidar.hidden_channels=8", "lidar.point_channels=[8,8]"],
        LATE_FUSION,
    ],
    ids=["middle_fusion", "late_fusion"],
)
def test_torchscript_export_of_fusion_models_matches_eager(world, tmp_path, overrides):
    """LiDAR fusion models export too: traced on 2 samples, the module gives the eager descriptors on 3
    others whose valid points differ (a data-dependent scatter frozen by the trace would not)."""
    from bevpr.inference.export import export_torchscript, input_names, load_exported

    over = [*overrides, "data.max_points=1024"]
    lz = Localizer.from_checkpoint(save_checkpoint(train_cfg(world.parent, *over), tmp_path / "f.ckpt"))
    ds = lz.dataset(world, "query", "test")
    first = torch.utils.data.default_collate([ds[i] for i in range(2)])
    other = torch.utils.data.default_collate([ds[i] for i in range(2, 5)])
    other["points_valid"][1, 200:] = False  # fewer points in one sample, none dropped in the others
    names = input_names(lz.model)
    assert names[-3:] == ("points", "points_valid", "T_body_lidar")
    exported = load_exported(export_torchscript(lz.model, first, tmp_path / "fusion.pt"))
    with torch.inference_mode():
        eager = lz.embed(other, want_bev=False)["descriptor"]
        d = exported(*(other[k] for k in names))[0]
    assert d.shape == eager.shape and not torch.equal(d[0], d[1])
    torch.testing.assert_close(d, eager, atol=1e-5, rtol=1e-4)
    del first["points"]
    with pytest.raises(LocalizeError, match=r"lacks \['points'\]"):
        export_torchscript(lz.model, first, tmp_path / "never.pt")
    assert not (tmp_path / "never.pt").exists()


@pytest.mark.parametrize(("dx", "dy", "d_deg"), [(4.0, 0.0, 0.0), (0.0, -4.0, 0.0), (4.0, 4.0, 90.0)])
def test_metric_pose_of_a_moved_rig_end_to_end(loc, dx, dy, d_deg):
    """Move the body frame against the cameras, T_body_cam <- T(dx, dy) R_z(d) T_body_cam: the new body
    origin is the old one minus R(yaw)(dx, dy) in the map, and its yaw is yaw - d. The vanilla BEV is
    exactly equivariant to whole-cell moves (4 m cells here), so the pose against the unmoved map frame
    must recover that map pose (images untouched: the answer is known exactly), or its half-turn twin.

    The twin: the untrained model's BEV of a straight street is nearly symmetric under a half turn, so the
    coarse yaw may pick yaw + 180 degrees; the translation estimated at that yaw is then the twin position
    m - R(yaw + pi)(dx, dy), just as exact. Which one wins depends on the CPU's float rounding (frame 2 at
    dx = 4 m took the twin on an AMD EPYC without AVX-512, the exact pose elsewhere). A wrong translation for
    the chosen yaw, a sign error or a wrong frame fails either way."""
    m = loc.map
    ds = loc.dataset(m.dataset_root, "db", "test")
    d = math.radians(d_deg)
    for i in (2, 5):
        s = ds[i]
        T, new_yaw, _, _ = rotate_body_frame(d, s["T_body_cam"].numpy(), float(m.yaws[i]))
        T[:, 0, 3] += dx  # translation in the rotated body frame, applied after the rotation
        T[:, 1, 3] += dy
        s["T_body_cam"] = torch.from_numpy(T)
        r = loc.localize(s, top_k=len(m))[0]
        j = int(np.flatnonzero(r.db_indices == i)[0])  # the unmoved frame among the candidates
        c = r.candidates
        y = float(m.yaws[i]) - d  # the moved body's map yaw
        twin = abs(math.degrees(wrap_to_pi(c["yaw"][j] - new_yaw))) > 90.0
        yy = y + math.pi if twin else y
        expect = m.positions[i] - np.array(
            [math.cos(yy) * dx - math.sin(yy) * dy, math.sin(yy) * dx + math.cos(yy) * dy]
        )
        assert np.hypot(c["x"][j] - expect[0], c["y"][j] - expect[1]) < 0.5, (c["x"][j], c["y"][j], expect, twin)
        assert abs(math.degrees(wrap_to_pi(c["yaw"][j] - new_yaw - (math.pi if twin else 0.0)))) < 2.0


def test_bad_query_input_and_maps_are_refused_by_name(loc, tmp_path):
    m = loc.map
    ds = loc.dataset(m.dataset_root, "query", "test")
    s = ds[0]
    no_cam = dict(s, image_valid=torch.zeros_like(s["image_valid"]))
    with pytest.raises(LocalizeError, match=r"batch rows \[0\] have no usable camera \('image_valid' all false\)"):
        loc.localize(no_cam)
    with pytest.raises(LocalizeError, match=r"the batch lacks \['images'\]"):
        loc.localize({k: v for k, v in s.items() if k != "images"})
    nan = torch.full((2, m.descriptors.shape[1]), float("nan"))
    with pytest.raises(LocalizeError, match=r"non-finite query descriptors in batch rows \[0, 1\]"):
        loc.localize_embedded(nan)
    with pytest.raises(MapMismatchError, match=r"query descriptors have shape \(2, 7\), the map's are 64-d"):
        loc.localize_embedded(torch.zeros(2, 7))
    # an empty map, and a map whose descriptors hold NaN, are refused on load naming the file and key
    empty = LocalizationMap(
        descriptors=m.descriptors[:0], positions=m.positions[:0], yaws=m.yaws[:0], frame_ids=m.frame_ids[:0],
        frames=m.frames[:0], session="db", region="test", dataset_root=m.dataset_root, fingerprint=m.fingerprint,
    )  # fmt: skip
    with pytest.raises(LocalizeError, match=r"empty: the map is empty \(0 frames\)"):
        empty.save(tmp_path / "empty")  # refused before anything is written
    assert not (tmp_path / "empty" / "map.json").exists()
    bad = LocalizationMap(**{**{k: getattr(m, k) for k in ("positions", "yaws", "frame_ids", "frames", "session",
                             "region", "dataset_root", "fingerprint")}, "descriptors": m.descriptors.copy()})  # fmt: skip
    bad.descriptors[3, 0] = np.nan
    with pytest.raises(LocalizeError, match=r"nan: 'descriptors' has non-finite values in 1 rows \(first \[3\]\)"):
        bad.save(tmp_path / "nan")
    assert not (tmp_path / "nan" / "map.json").exists()
    assert loc.map is m  # nothing replaced by a refused map


def test_cli_on_an_own_rig_recording(ckpt, tmp_path):
    """Another rig (two distorted 40x30 cameras, converted by bevpr.data.own_rig): the model localizes
    the frames of one run in a map of another (same poses) with the same CLI."""
    from bevpr.data import own_rig
    from tests.fixtures.own_rig_raw import write_own_rig

    write_own_rig(tmp_path / "raw", sessions=("run1", "run2"), n_frames=3)
    root = own_rig.convert_own_rig(tmp_path / "raw", tmp_path / "prepared", image_size=[24, 32], image_ext=".png")
    over = [
        f"checkpoint={ckpt}",
        f"map.root={root}",
        "map.session=run1",
        "query.session=run2",
        f"output_dir={tmp_path / 'out'}",
        "top_k=2",
    ]
    with initialize_config_dir(CONF, version_base="1.3"):
        s = run_localization(compose("localize", overrides=over))
    assert s["queries"] == 3 and s["map_frames"] == 3 and np.isfinite(s["median_position_error_m"])
    assert (tmp_path / "out" / "localize.json").is_file() and (tmp_path / "out" / "trajectory.png").is_file()


# ------------------------------------------------------------------------------------------------ finer pose BEV
def test_encoder_at_another_grid_shares_its_weights(loc):
    enc = loc.model.encoder
    same, finer = enc.at_grid(enc.grid_size), enc.at_grid(2 * enc.grid_size)
    assert all(a is b for a, b in zip(finer.parameters(), enc.parameters()))
    assert finer.voxels.shape[0] == 4 * enc.voxels.shape[0] and enc.grid_size == 16  # the original is untouched
    ds = loc.dataset(loc.map.dataset_root, "query", "test")
    batch = torch.utils.data.default_collate([ds[i] for i in range(3)])
    with torch.inference_mode():
        plain = loc.model.outputs(batch, keep_bev=True)
        again = loc.model.outputs(batch, keep_bev=True, bev_encoder=same)
        fine = loc.model.outputs(batch, keep_bev=True, bev_encoder=finer)
    assert torch.equal(again["bev"], plain["bev"])
    assert torch.equal(fine["descriptor"], plain["descriptor"]) and fine["bev"].shape[-2:] == (32, 32)
    with pytest.raises(ValueError, match="grid_size must be a positive integer"):
        enc.at_grid(0)


def test_finer_pose_grid_recovers_a_half_cell_move(ckpt, loc, tmp_path):
    """A 2 m move is half a cell of the model's 16-cell grid (4 m) but a whole cell of a 32-cell pose
    grid, where the equivariant vanilla BEV moves exactly: the pose on the finer grid recovers it."""
    from dataclasses import replace

    fine = Localizer.from_checkpoint(ckpt, pose=replace(loc.pose, bev_grid_size=32, fuse_radius_m=0.0))
    m = fine.build_map(loc.map.dataset_root, "db", region="test", batch_size=8)
    assert m.bev.shape[-2:] == (32, 32) and fine.pose_grid_size == 32
    ds = fine.dataset(m.dataset_root, "db", "test")
    for i in (2, 5):
        for dx, dy in ((2.0, 0.0), (0.0, -2.0)):
            s = ds[i]
            T = s["T_body_cam"].numpy().copy()
            T[:, 0, 3] += dx
            T[:, 1, 3] += dy
            s["T_body_cam"] = torch.from_numpy(T)
            r = fine.localize(s, top_k=len(m))[0]
            j = int(np.flatnonzero(r.db_indices == i)[0])
            y = float(m.yaws[i])
            expect = m.positions[i] - np.array(
                [math.cos(y) * dx - math.sin(y) * dy, math.sin(y) * dx + math.cos(y) * dy]
            )
            err = np.hypot(r.candidates["x"][j] - expect[0], r.candidates["y"][j] - expect[1])
            assert err < 0.25, (i, dx, dy, err)
    # the map keeps the finer BEVs: a localizer on the model's own grid refuses it, naming the setting
    path = fine.save_map(tmp_path / "fine_map")
    with pytest.raises(MapMismatchError, match=r"32 x 32-cell BEVs.*16 x 16 cells.*pose\.bev_grid_size"):
        Localizer.from_checkpoint(ckpt).load_map(path)


def test_finer_pose_grid_needs_a_grid_free_encoder(world, tmp_path):
    from bevpr.errors import ConfigError
    from bevpr.inference.pose import PoseConfig

    over = ["encoder=deformable", "encoder.grid_size=8", "encoder.num_layers=1", "aggregator.crop=8"]
    lz = Localizer.from_checkpoint(
        save_checkpoint(train_cfg(world.parent, *over), tmp_path / "d.ckpt"), pose=PoseConfig(bev_grid_size=16)
    )
    ds = lz.dataset(world, "query", "test")
    with pytest.raises(ConfigError, match=r"pose\.bev_grid_size=16: the DeformableBEVEncoder encoder's weights"):
        lz.embed(torch.utils.data.default_collate([ds[0]]))


def test_lidar_pose_bev_recovers_a_moved_scan_end_to_end(world, tmp_path):
    """pose.bev_source=lidar (a raster of the scan as the pose BEV, any grid): move the body frame against
    the scan, p -> R(-d)(p - t) for a body moved by t and turned by d; the pose against the unmoved map
    frame recovers the moved body's map pose, p_i + R(yaw_i) t and yaw_i + d (images untouched)."""
    from bevpr.errors import ConfigError
    from bevpr.inference.pose import PoseConfig

    over = [*EQUIVARIANT_VANILLA, "fusion=lidar", "lidar.hidden_channels=8", "lidar.point_channels=[8,8]"]
    ck = save_checkpoint(train_cfg(world.parent, *over), tmp_path / "f.ckpt")
    pose = PoseConfig(bev_source="lidar", bev_grid_size=64, fuse_radius_m=0.0, iterations=2)
    lz = Localizer.from_checkpoint(ck, pose=pose)
    m = lz.build_map(world, "db", region="test", batch_size=8)
    assert m.bev.shape[-2:] == (64, 64) and m.meta["pose_bev_source"] == "lidar"
    ds = lz.dataset(world, "db", "test")
    t, d = np.array([0.7, -0.45]), math.radians(3.0)
    pos_err, yaw_err = [], []
    for i in range(len(m)):
        s = ds[i]
        p = s["points"].numpy().copy()
        rel = p[:, :2] - t
        p[:, 0] = math.cos(d) * rel[:, 0] + math.sin(d) * rel[:, 1]
        p[:, 1] = -math.sin(d) * rel[:, 0] + math.cos(d) * rel[:, 1]
        s["points"] = torch.from_numpy(p)
        r = lz.localize(s, top_k=len(m))[0]
        j = int(np.flatnonzero(r.db_indices == i)[0])  # the unmoved frame among the candidates
        y = float(m.yaws[i])
        expect = m.positions[i] + np.array(
            [math.cos(y) * t[0] - math.sin(y) * t[1], math.sin(y) * t[0] + math.cos(y) * t[1]]
        )
        pos_err.append(np.hypot(r.candidates["x"][j] - expect[0], r.candidates["y"][j] - expect[1]))
        yaw_err.append(abs(math.degrees(wrap_to_pi(r.candidates["yaw"][j] - (y + d)))))
    # the tiny world's 8-beam scans are sparse (errors up to 0.24 m, 1.8 deg seen); a sign or axis error
    # would be off by 1.6 m (2 |t|) or 6 deg (2 d)
    assert np.median(pos_err) < 0.25 and max(pos_err) < 0.4, pos_err
    assert max(yaw_err) < 2.5, yaw_err
    # a map of LiDAR pose BEVs is refused by a localizer of image pose BEVs, naming the setting
    path = lz.save_map(tmp_path / "lidar_map")
    with pytest.raises(MapMismatchError, match=r"pose.bev_source=lidar.*pose.bev_source=image"):
        Localizer.from_checkpoint(ck, pose=PoseConfig(bev_grid_size=64)).load_map(path)
    # a model without LiDAR input has no scan to raster
    rgb = save_checkpoint(train_cfg(world.parent, *EQUIVARIANT_VANILLA), tmp_path / "rgb.ckpt")
    with pytest.raises(ConfigError, match=r"pose.bev_source=lidar: this model takes no LiDAR input"):
        Localizer.from_checkpoint(rgb, pose=PoseConfig(bev_source="lidar"))
    rgb_loc = Localizer.from_checkpoint(rgb)
    with pytest.raises(ConfigError, match=r"pose.bev_source=lidar: this model takes no LiDAR input"):
        rgb_loc.pose = PoseConfig(bev_source="lidar")  # set later, as the experiments do
