"""conf/experiment/*: every experiment composes with the train config, selects the paper's components,
builds a model (tiny sizes), and its sweep grid expands in a Hydra multirun."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

import bevpr  # noqa: F401
from bevpr.models.build import build_place_model
from tests.fixtures.config import CONF, compose_train

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))

# experiment -> (encoder target class, aggregator class, fusion mode)
EXPECTED = {
    "table1_panorama_rgb": ("PanoramaEncoder", "GeMHead", "none"),
    "table1_bev_rgb_gem": ("DeformableBEVEncoder", "GeMHead", "none"),
    "table1_bev_rgb_dft": ("DeformableBEVEncoder", "DFTHead", "none"),
    "table1_panorama_fusion": ("PanoramaEncoder", "GeMHead", "late"),
    "table1_bev_fusion_gem": ("DeformableBEVEncoder", "GeMHead", "middle"),
    "table1_bev_fusion_dft": ("DeformableBEVEncoder", "DFTHead", "middle"),
    "table2_vanilla_rgb": ("VanillaBEVEncoder", "DFTHead", "none"),
    "table2_deformable_rgb": ("DeformableBEVEncoder", "DFTHead", "none"),
    "table2_vanilla_fusion": ("VanillaBEVEncoder", "DFTHead", "middle"),
    "table2_deformable_fusion": ("DeformableBEVEncoder", "DFTHead", "middle"),
    "backbone_ablation": ("DeformableBEVEncoder", "DFTHead", "none"),
    "robustness_calibration": ("DeformableBEVEncoder", "DFTHead", "none"),
    "robustness_sync": ("DeformableBEVEncoder", "DFTHead", "none"),
}
# small enough to build every model in well under a second
TINY = ["backbone=tiny", "model.bev_channels=8", "model.num_rings=16", "model.num_sectors=32"]
TINY_ENCODER = {
    "Vanilla": ["encoder.grid_size=8", "encoder.num_heights=2"],
    "Deformable": ["encoder.grid_size=8", "encoder.num_anchors=2", "encoder.num_layers=1"],
    "Panorama": ["encoder.out_channels=16"],
}


FUSION_MODES = {None: "none", "bevpr.models.fusion.MiddleFusion": "middle", "bevpr.models.fusion.LateFusion": "late"}


def fusion_mode(cfg) -> str:
    return FUSION_MODES[cfg.fusion.get("_target_")]


def test_every_experiment_is_listed_and_global():
    assert sorted(EXPECTED) == EXPERIMENTS
    for name in EXPERIMENTS:
        assert (CONF / "experiment" / f"{name}.yaml").read_text().startswith("# @package _global_"), name


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_and_builds(name):
    enc, agg, fusion = EXPECTED[name]
    cfg = compose_train(f"+experiment={name}")
    assert cfg.encoder._target_.endswith(enc) and cfg.aggregator._target_.endswith(agg)
    assert fusion_mode(cfg) == fusion
    assert cfg.paths.root == f"outputs/experiments/{name}"
    kind = enc.replace("BEVEncoder", "").replace("Encoder", "")
    small = compose_train(f"+experiment={name}", *TINY, *TINY_ENCODER[kind])
    model = build_place_model(small)  # ConfigError for a meaningless combination
    assert model.is_bev == (kind != "Panorama") and model.needs_lidar == (fusion != "none")


@pytest.mark.parametrize("name,data", [("table2_deformable_fusion", "nclt"), ("table1_panorama_fusion", "oxford")])
def test_experiments_compose_with_the_paper_datasets(name, data):
    c = compose_train(f"+experiment={name}", f"data={data}")
    assert (
        c.data.name == data and c.encoder._target_.endswith(EXPECTED[name][0]) and fusion_mode(c) == EXPECTED[name][2]
    )


@pytest.mark.parametrize(
    "name,key,values",
    [
        ("robustness_calibration", "data.world.sessions.query.faults.rot_sigma_deg", "0.0,1.0,2.0,4.0"),
        ("robustness_sync", "data.world.sessions.query.faults.time_offset_s", "0.0,0.02,0.05,0.1"),
        ("backbone_ablation", "backbone", "resnet18,resnet34,resnet50,efficientnet_b0"),
    ],
)
def test_sweep_grid_values_compose(name, key, values):
    cfg = compose_train(f"+experiment={name}", hydra_cfg=True)
    params = cfg.hydra.sweeper.params
    assert params[key] == values
    vals = values.split(",")
    for v in (vals[0], vals[-1]):
        c = compose_train(f"+experiment={name}", f"{key}={v}")
        if key.startswith("data."):
            assert float(c.data.world.sessions.query.faults[key.rsplit(".", 1)[-1]]) == float(v)
        else:
            assert c.backbone.name == v


APP = textwrap.dedent(
    """
    import hydra
    import bevpr  # noqa: F401

    @hydra.main(version_base="1.3", config_path="{conf}", config_name="train")
    def main(cfg):
        print("JOB", cfg.encoder._target_.rsplit(".", 1)[-1], cfg.data.world.sessions.query.faults.time_offset_s,
              cfg.seed, cfg.paths.root, flush=True)

    main()
    """
)


def test_multirun_expands_the_experiment_sweep(tmp_path):
    """The sweep grid in the experiment (hydra.sweeper.params) times the command line's seed list."""
    app = tmp_path / "app.py"
    app.write_text(APP.format(conf=CONF))
    r = subprocess.run(
        [sys.executable, str(app), "-m", "+experiment=robustness_sync", "seed=3", f"hydra.sweep.dir={tmp_path}/sw"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    jobs = [line.split()[1:] for line in r.stdout.splitlines() if line.startswith("JOB")]
    assert len(jobs) == 2 * 4
    assert {(j[0], float(j[1])) for j in jobs} == {
        (e, t) for e in ("VanillaBEVEncoder", "DeformableBEVEncoder") for t in (0.0, 0.02, 0.05, 0.1)
    }
    assert {j[2] for j in jobs} == {"3"} and {j[3] for j in jobs} == {"outputs/experiments/robustness_sync"}
