"""Backbones, PlaceModel composition and the config refusals of build_place_model."""

import pytest
import torch
import torchvision
from omegaconf import OmegaConf

from bevpr.models.aggregators import GeMHead
from bevpr.models.backbones import ImageBackbone
from bevpr.models.build import ConfigError, build_place_model
from bevpr.models.encoders.panorama import PanoramaEncoder
from bevpr.models.place_model import PlaceModel


@pytest.mark.parametrize(
    "name,stage,fuse,stride",
    [("tiny", 3, True, 8), ("tiny", 4, False, 32), ("resnet18", 3, True, 8), ("efficientnet_b0", 2, False, 8)],
)
def test_backbone_shapes(name, stage, fuse, stride):
    bb = ImageBackbone(name, out_stage=stage, out_channels=24, fuse_previous=fuse).eval()
    with torch.no_grad():
        y = bb(torch.randn(2, 3, 64, 96))
    assert bb.stride == stride and y.shape == (2, 24, 64 // stride, 96 // stride)


def test_backbone_missing_weights_message(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"never downloads.*backbone\.weights_path"):
        ImageBackbone("resnet18", pretrained=True)
    with pytest.raises(ValueError, match="unknown backbone 'vgg'"):
        ImageBackbone("vgg")


def test_backbone_loads_weights_from_path(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(ref.state_dict(), path)
    bb = ImageBackbone("resnet18", out_stage=2, fuse_previous=False, weights_path=str(path))
    torch.testing.assert_close(bb.stages[1][0].conv1.weight, ref.layer2[0].conv1.weight)


def test_panorama_place_model_descriptor():
    model = PlaceModel(ImageBackbone("tiny", out_channels=16), PanoramaEncoder(16, 32), GeMHead(32)).eval()
    out = model({"panorama": torch.randn(2, 3, 32, 128)})
    assert out["descriptor"].shape == (2, 32) and "polar_bev" not in out
    torch.testing.assert_close(out["descriptor"].norm(dim=1), torch.ones(2))


def _cfg(encoder, aggregator, fusion=None):
    return OmegaConf.create(
        {
            "model": {"num_rings": 40, "num_sectors": 120, "bev_channels": 16},
            "backbone": {"_target_": "bevpr.models.backbones.ImageBackbone", "name": "tiny", "out_channels": 16},
            "encoder": encoder,
            "aggregator": aggregator,
            "fusion": fusion or {"_target_": None, "out_channels": 16},
        }
    )


PANO = {"_target_": "bevpr.models.encoders.panorama.PanoramaEncoder", "in_channels": 16, "out_channels": 16}
GEM = {"_target_": "bevpr.models.aggregators.GeMHead", "in_channels": 16}
DFT = {"_target_": "bevpr.models.aggregators.DFTHead", "in_channels": 16}


def test_build_refuses_panorama_with_dft():
    m = build_place_model(_cfg(PANO, GEM))
    assert isinstance(m.aggregator, GeMHead) and m.yaw_head is None
    with pytest.raises(ConfigError, match="aggregator=dft needs a polar BEV"):
        build_place_model(_cfg(PANO, DFT))


def test_pretrained_true_loads_from_the_local_torch_cache(tmp_path, monkeypatch):
    """backbone.pretrained=true never downloads: torchvision's file in $TORCH_HOME/hub/checkpoints is used."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    weights = torchvision.models.ResNet18_Weights.DEFAULT
    cache = tmp_path / "hub" / "checkpoints"
    cache.mkdir(parents=True)
    fake = torchvision.models.resnet18(weights=None)  # a "cached" state dict with known values
    with torch.no_grad():
        fake.layer3[0].conv1.weight.fill_(0.125)
    torch.save(fake.state_dict(), cache / weights.url.rsplit("/", 1)[-1])
    bb = ImageBackbone("resnet18", out_stage=3, pretrained=True)
    assert torch.all(bb.stages[2][0].conv1.weight == 0.125)
