"""OmegaConf resolvers used by the configs (registered on import of :mod:`bevpr`).

``${add:a,b,...}`` sums numbers (e.g. fused channel counts), ``${mul:a,b}`` multiplies them.
"""

from __future__ import annotations

from omegaconf import OmegaConf


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("add", lambda *a: sum(a), replace=True)
    OmegaConf.register_new_resolver("mul", lambda a, b: a * b, replace=True)


register_resolvers()
