"""The model-to-data contract: PlaceModel.input_spec decides what the data loads (build_datamodule,
InputSpec.dataset_kwargs), and the polar grid is checked when the model is built."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import bevpr  # noqa: F401  (registers the OmegaConf resolvers)
from bevpr.data import keys
from bevpr.data.inputs import InputSpec, build_datamodule
from bevpr.errors import ConfigError
from bevpr.models.build import build_place_model
from tests.fixtures.place_world import data_config, write_place_dataset

CONF = str(Path(__file__).resolve().parents[2] / "conf")
SMALL = ["debug=fast", "model.num_rings=16", "model.num_sectors=32"]
SMALL_BEV = ["encoder=vanilla", "encoder.grid_size=8", *SMALL]
SMALL_PANORAMA = ["encoder=panorama", "encoder.out_channels=16", *SMALL]


def compose_cfg(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        return compose("train", overrides=list(overrides))


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_place_dataset(tmp_path_factory.mktemp("pd"), length=120.0, step=3.0, with_scans=True)


def test_spec_refuses_what_no_model_consumes():
    with pytest.raises(ConfigError, match="one of"):
        InputSpec(kind="video")
    with pytest.raises(ConfigError, match="model.num_rings"):
        InputSpec(kind="images")  # a BEV model without a polar grid
    with pytest.raises(ConfigError, match="positive"):
        InputSpec(kind="images", polar_grid=(0, 32))
    with pytest.raises(ConfigError, match="datamodule.panorama_size"):
        InputSpec(kind="panorama").dataset_kwargs(None)
    spec = InputSpec(kind="panorama", scans=1)
    assert spec.dataset_kwargs([16, 64]) == {"want_images": False, "panorama_hw": (16, 64), "load_scans": True}
    with pytest.raises(AttributeError):
        spec.kind = "images"  # frozen: the model's declaration cannot be edited on the way to the data


@pytest.mark.parametrize(
    "overrides,kind,scans",
    [
        (SMALL_BEV, "images", False),
        ([*SMALL_BEV, "fusion=lidar"], "images", True),
        (SMALL_PANORAMA, "panorama", False),
        ([*SMALL_PANORAMA, "fusion=late", "fusion.range_image.cols=64"], "panorama", True),
    ],
)
def test_the_data_loads_what_the_model_declares(root, overrides, kind, scans):
    cfg = compose_cfg(*overrides, "datamodule.panorama_size=[16,64]")
    model = build_place_model(cfg).eval()
    assert (model.input_spec.kind, model.input_spec.scans) == (kind, scans)
    dm = build_datamodule(cfg.datamodule, model.input_spec, data=data_config(root))
    dm.setup("validate")
    sample = dm.val_set[0]
    assert (keys.IMAGES in sample) == (kind == "images") and (keys.PANORAMA in sample) == (kind == "panorama")
    assert (keys.POINTS in sample) == scans
    batch = next(iter(dm.val_dataloader()))
    with torch.no_grad():
        out = model(batch)  # what was loaded is exactly what the model runs on
    assert out["descriptor"].shape[0] == len(batch[keys.INDEX])


def test_a_datamodule_config_cannot_contradict_the_model(root):
    cfg = compose_cfg(*SMALL_BEV)
    spec = build_place_model(cfg).input_spec
    dm_cfg = OmegaConf.to_container(cfg.datamodule, resolve=True)
    # configs inside checkpoints written before the spec carry these keys: accepted where they agree
    legacy = dict(dm_cfg, input=None, load_scans=False, data=data_config(root))
    assert build_datamodule(legacy, spec).input == "images"
    with pytest.raises(ConfigError, match=r"datamodule.input=panorama contradicts the model"):
        build_datamodule(dict(legacy, input="panorama"), spec)
    with pytest.raises(ConfigError, match=r"datamodule.load_scans=True"):
        build_datamodule(dict(legacy, load_scans=True), spec)


def test_polar_grid_is_checked_when_the_model_is_built():
    with pytest.raises(ConfigError, match=r"aggregator=dft .* model.num_rings=8 x model.num_sectors=32"):
        build_place_model(compose_cfg(*SMALL_BEV, "model.num_rings=8"))
    with pytest.raises(ConfigError, match=r"lidar.num_rings/num_sectors = \(16, 64\) .* model.num_rings/num_sectors"):
        build_place_model(compose_cfg(*SMALL_BEV, "fusion=lidar", "lidar.num_sectors=64"))
    with pytest.raises(ConfigError, match="model.num_rings and model.num_sectors"):
        build_place_model(compose_cfg(*SMALL_BEV, "model.num_rings=null"))
    # the one definition reaches the LiDAR branch by interpolation
    model = build_place_model(compose_cfg(*SMALL_BEV, "fusion=lidar", "model.num_sectors=48"))
    assert model.input_spec.polar_grid == (16, 48) == (model.fusion.lidar.num_rings, model.fusion.lidar.num_sectors)
