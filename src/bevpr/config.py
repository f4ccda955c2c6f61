"""OmegaConf resolvers used by the configs (registered on import of :mod:`bevpr`).

``${add:a,b,...}`` sums numbers (the fused channel count of ``fusion=lidar``).
``${pose_default:name}`` is the default of a :class:`bevpr.inference.pose.PoseConfig` field: the
``pose=bev`` group takes its values from there, so the Python API and the CLI share one default.
"""

from __future__ import annotations

from omegaconf import OmegaConf


def pose_default(name: str):
    """Default of the PoseConfig field ``name`` (a tuple as a list, for OmegaConf)."""
    import dataclasses

    from bevpr.inference.pose import PoseConfig  # imported when a config is resolved, not with bevpr

    fields = {f.name: f for f in dataclasses.fields(PoseConfig)}
    if name not in fields:
        raise KeyError(f"pose_default: PoseConfig has no field '{name}' (fields: {sorted(fields)})")
    value = fields[name].default
    return list(value) if isinstance(value, tuple) else value


def register_resolvers() -> None:
    OmegaConf.register_new_resolver("add", lambda *a: sum(a), replace=True)
    OmegaConf.register_new_resolver("pose_default", pose_default, replace=True)


register_resolvers()
