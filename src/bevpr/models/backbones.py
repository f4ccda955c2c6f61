"""Image backbones: torchvision ResNet-18/34/50, EfficientNet-B0, and a tiny CNN for tests.

The trunk is truncated after a configurable stage (1..4, strides 4, 8, 16, 32). With
``fuse_previous`` the last kept stage is upsampled and fused with the one before it (as Simple-BEV and
the paper's release do with layer2 + layer3), giving features at the previous stage's stride. A final
1x1 conv maps to ``out_channels``.

Pretrained weights are never downloaded: ``pretrained=True`` loads torchvision's file from the local
torch hub cache (``$TORCH_HOME/hub/checkpoints``), or ``weights_path`` loads a given state dict.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
import torchvision
from torch import nn

RESNET_CHANNELS = {"resnet18": (64, 128, 256, 512), "resnet34": (64, 128, 256, 512), "resnet50": (256, 512, 1024, 2048)}
EFFICIENTNET_CHANNELS = (24, 40, 112, 320)
TINY_CHANNELS = (16, 32, 64, 96)
STAGE_STRIDES = (4, 8, 16, 32)
NAMES = ("resnet18", "resnet34", "resnet50", "efficientnet_b0", "tiny")

_WEIGHTS = {
    "resnet18": "ResNet18_Weights",
    "resnet34": "ResNet34_Weights",
    "resnet50": "ResNet50_Weights",
    "efficientnet_b0": "EfficientNet_B0_Weights",
}


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _tiny_stages() -> list[nn.Module]:
    c = TINY_CHANNELS
    return [
        nn.Sequential(_conv_bn_relu(3, c[0], 2), _conv_bn_relu(c[0], c[0], 2)),
        _conv_bn_relu(c[0], c[1], 2),
        _conv_bn_relu(c[1], c[2], 2),
        _conv_bn_relu(c[2], c[3], 2),
    ]


def _resolve_weights_file(name: str) -> Path:
    """Path of torchvision's default weights for ``name`` in the local hub cache (may not exist)."""
    weights = getattr(torchvision.models, _WEIGHTS[name]).DEFAULT
    filename = Path(weights.url).name
    return Path(torch.hub.get_dir()) / "checkpoints" / filename


def load_pretrained_state(name: str, weights_path: str | None) -> dict[str, torch.Tensor]:
    """State dict of the full torchvision model, from ``weights_path`` or the local cache; clear error if absent."""
    if name not in _WEIGHTS:
        raise ValueError(f"backbone '{name}' has no pretrained weights; set backbone.pretrained=false")
    path = Path(weights_path) if weights_path else _resolve_weights_file(name)
    if not path.is_file():
        raise FileNotFoundError(
            f"pretrained weights for backbone '{name}' not found at {path}. bevpr never downloads: copy torchvision's "
            f"'{_resolve_weights_file(name).name}' into {_resolve_weights_file(name).parent} (or set TORCH_HOME), or pass "
            "backbone.weights_path=/path/to/state_dict.pth, or set backbone.pretrained=false for random init."
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    return state


class ImageBackbone(nn.Module):
    """(N, 3, H, W) ImageNet-normalized images -> (N, out_channels, H / stride, W / stride).

    Args:
        name: one of resnet18, resnet34, resnet50, efficientnet_b0, tiny.
        out_stage: last trunk stage kept, 1..4 (stride 4, 8, 16, 32).
        out_channels: channels of the returned features.
        fuse_previous: fuse the last stage (upsampled) with the previous one; stride becomes the previous one's.
        pretrained: load torchvision ImageNet weights from the local cache (or ``weights_path``).
        weights_path: explicit state-dict file for the full torchvision model.
    """

    def __init__(
        self,
        name: str = "resnet18",
        out_stage: int = 3,
        out_channels: int = 128,
        fuse_previous: bool = True,
        pretrained: bool = False,
        weights_path: str | None = None,
    ):
        super().__init__()
        if name not in NAMES:
            raise ValueError(f"unknown backbone '{name}'; expected one of {NAMES}")
        if not 1 <= out_stage <= 4:
            raise ValueError(f"backbone.out_stage must be in 1..4, got {out_stage}")
        if fuse_previous and out_stage == 1:
            raise ValueError("backbone.fuse_previous needs out_stage >= 2")
        self.name = name
        self.out_stage = out_stage
        self.fuse_previous = fuse_previous
        stages, channels = self._build_trunk(name, pretrained or weights_path is not None, weights_path)
        self.stages = nn.ModuleList(stages[:out_stage])
        c_last = channels[out_stage - 1]
        if fuse_previous:
            c_prev = channels[out_stage - 2]
            self.fuse = nn.Sequential(
                _conv_bn_relu(c_last + c_prev, out_channels), _conv_bn_relu(out_channels, out_channels)
            )
            self.stride = STAGE_STRIDES[out_stage - 2]
        else:
            self.fuse = None
            self.stride = STAGE_STRIDES[out_stage - 1]
        self.head = nn.Conv2d(out_channels if fuse_previous else c_last, out_channels, 1)
        self.out_channels = out_channels

    @staticmethod
    def _build_trunk(name: str, pretrained: bool, weights_path: str | None) -> tuple[list[nn.Module], tuple[int, ...]]:
        if name == "tiny":
            if pretrained:
                raise ValueError("backbone 'tiny' has no pretrained weights; set backbone.pretrained=false")
            return _tiny_stages(), TINY_CHANNELS
        model = getattr(torchvision.models, name)(weights=None)
        if pretrained:
            missing, unexpected = model.load_state_dict(load_pretrained_state(name, weights_path), strict=False)
            trunk_missing = [k for k in missing if not k.startswith(("fc.", "classifier."))]
            if trunk_missing:
                raise ValueError(f"pretrained weights for '{name}' lack trunk keys, e.g. {trunk_missing[:3]}")
        if name.startswith("resnet"):
            stem = nn.Sequential(model.conv1, model.bn1, model.relu, model.maxpool, model.layer1)
            return [stem, model.layer2, model.layer3, model.layer4], RESNET_CHANNELS[name]
        f = model.features
        return [
            nn.Sequential(*f[:3]),
            f[3],
            nn.Sequential(f[4], f[5]),
            nn.Sequential(f[6], f[7]),
        ], EFFICIENTNET_CHANNELS

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        feats = []
        x = images
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        if self.fuse is not None:
            prev = feats[-2]
            up = F.interpolate(x, size=prev.shape[-2:], mode="bilinear", align_corners=False)
            x = self.fuse(torch.cat([up, prev], dim=1))
        return self.head(x)
