"""OmegaConf resolvers used by the configs (registered on import of :mod:`bevpr`).

``${add:a,b,...}`` sums numbers (the fused channel count of ``fusion=lidar``).
"""

from __future__ import annotations

from omegaconf import OmegaConf


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("add", lambda *a: sum(a), replace=True)


register_resolvers()
