"""Panorama baseline encoder (paper's panorama pipeline): backbone features of the equirectangular
panorama, projected to the descriptor dimension, for image-level GeM pooling."""

from __future__ import annotations

import torch
from torch import nn


class PanoramaEncoder(nn.Module):
    """(B, in_channels, h, w) panorama features -> (B, out_channels, h, w) (1x1 conv + BN + ReLU).

    ReLU keeps the map non-negative, as GeM pooling expects.
    """

    input = "panorama"  # what the data must provide (PlaceModel.input_spec); any size (datamodule.panorama_size)

    def __init__(self, in_channels: int, out_channels: int = 256):
        super().__init__()
        self.out_channels = out_channels
        self.proj = nn.Sequential(
            nn.Conv2d(in_channels, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels), nn.ReLU()
        )

    def forward(self, features: torch.Tensor, batch: dict | None = None) -> torch.Tensor:
        return self.proj(features)
