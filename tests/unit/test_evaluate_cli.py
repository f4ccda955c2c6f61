"""bevpr.evaluate / bevpr.benchmark: overrides typed as for training, merged into the checkpoint's config;
files written; unknown sessions and unusable rigs refused naming the key."""

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from bevpr.data.format import PlaceDatasetError
from bevpr.evaluate import merge_into_checkpoint_config, plain_overrides_to_forced, run_evaluation
from tests.fixtures.place_world import data_config, write_place_dataset

CONF = str(Path(__file__).resolve().parents[2] / "conf")
TINY_MODEL = [
    "backbone=tiny",
    "model.bev_channels=8",
    "model.num_rings=8",
    "model.num_sectors=16",
    "encoder=vanilla",
    "encoder.grid_size=16",
    "encoder.num_heights=4",
    "encoder.num_refine=0",
    "aggregator=dft",
    "aggregator.crop=4",
]


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    d = tmp_path_factory.mktemp("evalcli")
    sessions = {"db": {"offset": 0.0}, "query": {"offset": 0.6, "backward": True}, "night": {"offset": -0.4}}
    root = write_place_dataset(d / "data", sessions=sessions, length=120.0, step=3.0, width=32, height=16)
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("train", overrides=[*TINY_MODEL, f"paths.output_dir={d}/run"])
    cfg.data = OmegaConf.create(data_config(root, image_size=[16, 32]))
    from bevpr.training.module import PlaceRecognitionModule

    torch.manual_seed(0)
    module = PlaceRecognitionModule(cfg)
    path = d / "best.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)
    return path


def _eval_cfg(name, *overrides):
    with initialize_config_dir(CONF, version_base="1.3"):
        return compose(name, overrides=plain_overrides_to_forced(list(overrides)))


def test_plain_overrides_become_forced_and_compose():
    assert plain_overrides_to_forced(["data.seed=7", "+data.x=1", "split=val", "datamodule.num_workers=0"]) == [
        "++data.seed=7",
        "+data.x=1",
        "split=val",
        "++datamodule.num_workers=0",
    ]
    cfg = _eval_cfg("evaluate", "ckpt_path=x", "data.seed=7", "data.test.queries=[query,night]")
    assert cfg.data.seed == 7 and list(cfg.data.test.queries) == ["query", "night"]


def test_merge_into_checkpoint_config_checks_keys():
    train = OmegaConf.create(
        {"data": {"seed": 0, "rig": "default", "test": {"queries": ["query", "x", "y"]}}, "datamodule": {}}
    )
    ev = OmegaConf.create({"data": {"seed": 7, "test": {"queries": ["night"]}}})
    m = merge_into_checkpoint_config(train, ev)
    assert m.data.seed == 7 and list(m.data.test.queries) == ["night"] and m.data.rig == "default"
    assert train.data.seed == 0  # the checkpoint's config is not modified
    with pytest.raises(ValueError, match=r"data\.sed: not a key of the checkpoint's config .*'seed'.*\+data\.sed="):
        merge_into_checkpoint_config(train, OmegaConf.create({"data": {"sed": 7}}))
    assert merge_into_checkpoint_config(train, OmegaConf.create({"data": {"new": 1}}), ["data.new"]).data.new == 1


def test_evaluate_writes_per_session_files(ckpt, tmp_path):
    out = tmp_path / "ev"
    cfg = _eval_cfg(
        "evaluate",
        f"ckpt_path={ckpt}",
        "data.test.queries=[night,query]",
        "datamodule.num_workers=0",
        f"paths.output_dir={out}",
    )
    m = run_evaluation(cfg)
    assert m["test/R@1"] == m["test/night/R@1"] and "test/query/R@1" in m
    assert {"test_metrics.json", "test_summary.json", "test_queries.csv", "checkpoint_config.yaml"} <= {
        p.name for p in out.iterdir()
    }
    n = m["test/night/queries_evaluated"]
    assert n > 0 and m["test/night/R@1"] * n == pytest.approx(round(m["test/night/R@1"] * n))


def test_evaluate_refuses_unknown_session_and_typo(ckpt, tmp_path):
    cfg = _eval_cfg("evaluate", f"ckpt_path={ckpt}", "data.test.queries=[query,fog]", f"paths.output_dir={tmp_path}")
    with pytest.raises(PlaceDatasetError, match=r"data\.test\.queries: unknown session 'fog'; the dataset's sessions"):
        run_evaluation(cfg)
    cfg = _eval_cfg("evaluate", f"ckpt_path={ckpt}", "data.revisit_radus=5", f"paths.output_dir={tmp_path}")
    with pytest.raises(ValueError, match="data.revisit_radus: not a key"):
        run_evaluation(cfg)


def test_rig_without_usable_camera_is_refused():
    from bevpr.data.format import CameraCalibration, RigCalibration
    from bevpr.evaluation.rig_check import check_rig_usable, usable_cameras
    from bevpr.geometry.transforms import make_se3

    K = np.array([[20.0, 0, 16], [0, 20, 8], [0, 0, 1]])
    # camera z = body z: looks up, from a 20 m mast above the BEV volume (heights 0-8 m)
    down = CameraCalibration("down", K, 32, 16, make_se3(np.eye(3), [0, 0, 20.0]))
    fwd = CameraCalibration("fwd", K, 32, 16, make_se3(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0, 0, 1.5]))
    assert usable_cameras(RigCalibration((down, fwd), np.eye(4)), 32.0, [0, 8]) == ["fwd"]

    class S:
        name = "query"
        calibration = RigCalibration((down,), np.eye(4))

    with pytest.raises(
        PlaceDatasetError, match=r"data\.rig: session 'query' has no camera the model can use.*\['down'\]"
    ):
        check_rig_usable([S()], 32.0, [0.0, 8.0])


def test_benchmark_suites_and_run(ckpt, tmp_path):
    from bevpr.benchmark import benchmark_suites, run_benchmark

    syn = OmegaConf.create({"name": "synthetic", "seed": 0, "test": {"database": "db", "queries": ["query"]}})
    cfg = OmegaConf.create(
        {"sessions": ["query", "night"], "towns": [7, 8], "rigs": ["nclt_like"], "town_sessions": None}
    )
    suites = benchmark_suites(cfg, syn)
    assert [s["name"] for s in suites] == ["world", "town7", "town8", "town7-nclt_like"]
    assert suites[3]["overrides"] == {"data.seed": 7, "data.rig": "nclt_like"} and suites[1]["sessions"] == ["query"]
    with pytest.raises(ValueError, match="own town"):
        benchmark_suites(OmegaConf.create({"sessions": ["q"], "towns": [0]}), syn)
    out = tmp_path / "bench"
    bcfg = _eval_cfg("benchmark", f"ckpt_path={ckpt}", "datamodule.num_workers=0", f"paths.output_dir={out}")
    doc = run_benchmark(bcfg)  # a prepared dataset: its sessions only (towns/rigs need the synthetic world)
    assert [(r["label"], r["session"]) for r in doc["rows"]] == [("world", "query"), ("world", "night")]
    r1 = doc["rows"][1]["metrics"]["R@1"]
    assert r1["n"] > 0 and r1["block"][0] <= r1["value"] <= r1["block"][1]
    assert (out / "benchmark.md").read_text().startswith("| model / run | session |")
    assert (out / "world" / "test_queries.csv").is_file()
    # the benchmark of a second seed's checkpoint: bevpr.reporting.table gives mean +- std per suite and session
    from bevpr.reporting.runs import find_runs
    from bevpr.reporting.table import aggregate

    ck = torch.load(ckpt, weights_only=False)
    ck["hyper_parameters"]["cfg"]["seed"] = 1
    torch.save(ck, tmp_path / "seed1.ckpt")
    out1 = tmp_path / "bench1"
    run_benchmark(
        _eval_cfg(
            "benchmark", f"ckpt_path={tmp_path / 'seed1.ckpt'}", "datamodule.num_workers=0", f"paths.output_dir={out1}"
        )
    )
    rows = aggregate(find_runs(out) + find_runs(out1), metrics=("R@1",))
    assert [(r["label"], r["session"], r["seeds"]) for r in rows] == [
        ("world", "query", [0, 1]),
        ("world", "night", [0, 1]),
    ]
    assert rows[1]["metrics"]["R@1"]["std"] == 0.0 and rows[1]["metrics"]["R@1"]["value"] == r1["value"]


def test_naive_baseline_runs_on_the_evaluation_split(ckpt, tmp_path):
    from tests.fixtures.scripts import load_experiment

    naive_baseline = load_experiment("naive_baseline")

    from bevpr.reporting.compare import compare_runs
    from bevpr.reporting.results import read_results
    from bevpr.reporting.runs import find_runs

    ev = tmp_path / "model"
    run_evaluation(_eval_cfg("evaluate", f"ckpt_path={ckpt}", "datamodule.num_workers=0", f"paths.output_dir={ev}"))
    data = torch.load(ckpt, weights_only=False)["hyper_parameters"]["cfg"]["data"]
    naive_baseline.run(OmegaConf.create(data), "test", (4, 8), tmp_path / "naive.json", tmp_path / "naive")
    doc = read_results(tmp_path / "naive.json")
    assert doc["rows"][0]["session"] == "query" and "R@1" in doc["rows"][0]["metrics"]
    # same database, queries and exclusion as the model's evaluation: the paired comparison accepts them
    res = compare_runs(find_runs(ev), find_runs(tmp_path / "naive"), n_boot=200)
    assert res["query"]["a"]["n"] == res["query"]["b"]["n"] == doc["rows"][0]["metrics"]["R@1"]["n"]


def test_heldout_sessions_of_the_default_world():
    from bevpr.benchmark import heldout_sessions

    with initialize_config_dir(CONF, version_base="1.3"):
        data = compose("train", overrides=["data.test.queries=[night]"]).data
    s = heldout_sessions(data)
    assert s[0] == "night" and "db" not in s and "query" in s and len(s) == len(set(s))
