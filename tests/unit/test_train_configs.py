"""Composition of conf/train.yaml with every option of every group."""

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf

import bevpr  # noqa: F401  (resolvers)
from tests.fixtures.config import CONF, compose

GROUPS = [
    "data",
    "backbone",
    "encoder",
    "aggregator",
    "fusion",
    "lidar",
    "loss",
    "optimizer",
    "scheduler",
    "trainer",
    "logger",
    "callbacks",
    "debug",
]


def _options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(overrides, name="train", hydra_cfg=False):
    return compose(name, *overrides, hydra_cfg=hydra_cfg)


def _resolve(cfg):
    cfg = cfg.copy()
    cfg.paths.output_dir = "/tmp/x"
    return OmegaConf.to_container(cfg, resolve=True)


CASES = [(g, o) for g in GROUPS for o in _options(g)]


@pytest.mark.parametrize("group,option", CASES, ids=[f"{g}={o}" for g, o in CASES])
def test_every_group_option_composes(group, option):
    over = [f"{group}={option}"]
    if group == "fusion" and option in ("lidar",):
        over.append("encoder=deformable")
    if group == "aggregator" and option == "dft":
        over.append("encoder=deformable")
    if group == "fusion" and option == "late":
        over.append("encoder=panorama")
    cfg = _compose(over)
    res = _resolve(cfg)
    assert (
        res["model"]
        == {
            "num_rings": 40,
            "num_sectors": 120,
            "bev_channels": 128,
            "yaw_temperature": 10.0,
            "spectrum_centring": True,
        }
        or group == "debug"
    )


def test_defaults_are_the_deformable_dft_method():
    cfg = _resolve(_compose([]))
    assert cfg["encoder"]["_target_"].endswith("DeformableBEVEncoder")
    assert cfg["aggregator"]["_target_"].endswith("DFTHead")
    assert cfg["aggregator"]["centre"] is True  # spectrum centring; the paper's head is one switch away
    assert _resolve(_compose(["model.spectrum_centring=false"]))["aggregator"]["centre"] is False
    assert cfg["trainer"]["accelerator"] == "cpu" and cfg["fusion"]["_target_"] is None
    pano = _resolve(_compose(["encoder=panorama"]))
    assert pano["aggregator"]["_target_"].endswith("GeMHead")
    assert "panorama_size" not in pano["encoder"] and len(pano["datamodule"]["panorama_size"]) == 2


def test_encoder_picks_its_aggregator():
    assert _resolve(_compose(["encoder=panorama"]))["aggregator"]["_target_"].endswith("GeMHead")
    assert _resolve(_compose(["encoder=deformable"]))["aggregator"]["_target_"].endswith("DFTHead")
    assert _resolve(_compose(["encoder=deformable", "aggregator=gem"]))["aggregator"]["_target_"].endswith("GeMHead")


def test_debug_fast_uses_tiny_world_and_backbone():
    cfg = _resolve(_compose(["debug=fast"]))
    assert cfg["data"]["world"]["size"] == "tiny" and cfg["backbone"]["name"] == "tiny"
    assert cfg["trainer"]["max_epochs"] <= 3


def test_launchers_and_run_dirs():
    cfg = _compose(["hydra/launcher=submitit_slurm"], hydra_cfg=True)
    assert "SlurmLauncher" in cfg.hydra.launcher._target_
    cfg = _compose(["hydra/launcher=slurm"], hydra_cfg=True)
    assert cfg.hydra.launcher.gpus_per_node == 1 and "SlurmLauncher" in cfg.hydra.launcher._target_
    cfg = _compose([], hydra_cfg=True)
    sweep = OmegaConf.to_container(cfg.hydra.sweep, resolve=False)
    assert sweep["subdir"] == "${hydra.job.num}_${hydra.job.override_dirname}"


def test_typos_name_the_options():
    with pytest.raises(MissingConfigException, match="Available options") as e:
        _compose(["encoder=panoramma"])
    assert "panorama" in str(e.value) and "deformable" in str(e.value)
    with pytest.raises(ConfigCompositionException, match="seedd"):
        _compose(["seedd=3"])


def test_evaluate_config_composes():
    cfg = _compose(["ckpt_path=/x.ckpt"], name="evaluate")
    assert cfg.split == "test" and cfg.callbacks.recall._target_.endswith("RecallCallback")
