"""Export of the descriptor and BEV path for deployment (TorchScript, by tracing).

:func:`export_torchscript` traces :class:`ExportedPlaceModel` -- a :class:`PlaceModel` with tensor
inputs and outputs: camera models take ``images`` (B, V, 3, H, W), ``intrinsics`` (B, V, 3, 3),
``T_body_cam`` (B, V, 4, 4), ``image_valid`` (B, V) and return ``(descriptor (B, D), polar_bev
(B, C, R, S), bev (B, C, X, Y))``; panorama models take ``panorama`` (B, 3, Hp, Wp) and return
``(descriptor,)``. LiDAR fusion models (``fusion=lidar``, ``fusion=late``) take three more inputs after
those: ``points`` (B, P, 4) body frame, ``points_valid`` (B, P) bool and ``T_body_lidar`` (B, 4, 4)
(:func:`input_names` lists them in order). The file loads with ``torch.jit.load`` alone (no bevpr needed).

The deformable encoder gathers, per view, the BEV queries that view sees; traced, that gathering is
frozen for the traced calibration, so export switches it to the calibration-independent path
(``rebatch=False``: every query in every view, masked; the same numbers, tested). The LiDAR encoders
scatter points into their grid through tensor ops only (boolean masks, ``torch.unique``, ``index_add``, ``scatter_reduce``),
which the trace records as ops, so another batch size, point count or set of valid points gives the eager
numbers (tested for middle and late fusion).
"""

from __future__ import annotations

import copy
import io
from pathlib import Path

import torch
from torch import nn

from bevpr.data import keys
from bevpr.data.format import atomic_write_bytes
from bevpr.inference.errors import LocalizeError
from bevpr.inference.forward import embed_outputs

CAMERA_INPUTS = (keys.IMAGES, keys.INTRINSICS, keys.T_BODY_CAM, keys.IMAGE_VALID)
LIDAR_INPUTS = (keys.POINTS, keys.POINTS_VALID, keys.T_BODY_LIDAR)


def input_names(model: nn.Module) -> tuple[str, ...]:
    """Batch keys of the exported module's positional inputs, in order."""
    names = CAMERA_INPUTS if model.is_bev else (keys.PANORAMA,)
    return names + (LIDAR_INPUTS if model.needs_lidar else ())


class ExportedPlaceModel(nn.Module):
    """A PlaceModel with positional tensor inputs (see the module docstring)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.names = input_names(model)
        self.model = copy.deepcopy(model).eval()
        if hasattr(self.model.encoder, "rebatch"):
            self.model.encoder.rebatch = False
        self.is_bev = bool(model.is_bev)

    def forward(self, *inputs: torch.Tensor):
        batch = dict(zip(self.names, inputs))
        if not self.is_bev:
            return (self.model(batch)["descriptor"],)
        out = embed_outputs(self.model, batch)
        return out["descriptor"], out["polar_bev"], out["bev"]


def example_inputs(model: nn.Module, batch: dict) -> tuple[torch.Tensor, ...]:
    """The positional inputs of :class:`ExportedPlaceModel` taken from a batch (batch keys)."""
    names = input_names(model)
    missing = [k for k in names if k not in batch]
    if missing:
        raise LocalizeError(f"export: the example batch lacks {missing} (needs {list(names)})")
    return tuple(batch[k] for k in names)


@torch.inference_mode(False)
def export_torchscript(model: nn.Module, batch: dict, path: str | Path) -> Path:
    """Trace ``model`` on an example ``batch`` and save the TorchScript module to ``path`` (atomically)."""
    wrapper = ExportedPlaceModel(model)
    inputs = example_inputs(model, batch)
    with torch.no_grad():
        traced = torch.jit.trace(wrapper, inputs, check_trace=False)
    buf = io.BytesIO()
    torch.jit.save(traced, buf)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def load_exported(path: str | Path) -> torch.jit.ScriptModule:
    """Load an exported module; a missing or foreign file is a clear error naming it."""
    p = Path(path)
    try:
        return torch.jit.load(str(p), map_location="cpu")
    except Exception as e:  # noqa: BLE001
        raise LocalizeError(f"exported model {p}: cannot be loaded as TorchScript ({type(e).__name__}: {e})") from e
