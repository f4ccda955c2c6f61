"""bevpr: 360-degree place recognition from multi-camera rigs (+ LiDAR) through a BEV representation."""

__version__ = "0.1.0"
