"""bevpr: 360-degree place recognition from multi-camera rigs (+ LiDAR) through a BEV representation."""

import logging as _logging

from bevpr import config as _config  # noqa: F401  (registers OmegaConf resolvers)

# FAISS logs at INFO every kernel it tries while importing ("Could not load library with AVX512-SPR support
# due to: ModuleNotFoundError(...)"): probing, not errors. Warnings stay visible; a failed import still raises.
_logging.getLogger("faiss.loader").setLevel(_logging.WARNING)

__version__ = "0.1.0"
