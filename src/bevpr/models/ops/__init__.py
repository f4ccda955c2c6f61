"""Pure-PyTorch operators used by the models (CPU and GPU alike, no compiled extensions)."""

from bevpr.models.ops.deformable_attention import multi_scale_deformable_attention

__all__ = ["multi_scale_deformable_attention"]
