"""bevpr: 360-degree place recognition from multi-camera rigs (+ LiDAR) through a BEV representation."""

from bevpr import config as _config  # noqa: F401  (registers OmegaConf resolvers)

__version__ = "0.1.0"
