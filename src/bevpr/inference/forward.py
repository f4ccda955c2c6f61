"""The place model's forward pass that also keeps the Cartesian BEV (for metric pose and export).

:meth:`PlaceModel.forward` returns the descriptor and the polar BEV; pose estimation also needs the
encoder's Cartesian BEV (B, C, X, Y), which the polar BEV is resampled from. :func:`embed_outputs`
runs the same steps as ``PlaceModel.forward`` for BEV models (tested equal) and keeps it.
"""

from __future__ import annotations

import torch


def embed_outputs(
    model: torch.nn.Module, batch: dict, want_bev: bool = True, bev_encoder: torch.nn.Module | None = None
) -> dict[str, torch.Tensor]:
    """Outputs of a :class:`~bevpr.models.place_model.PlaceModel` on a batch: ``descriptor`` (B, D);
    BEV models also ``polar_bev`` (B, C', R, S) (fused, as the model's) and, with ``want_bev``,
    ``bev`` (B, C, X, Y), the visual Cartesian BEV (rows body +x, columns body +y); from ``bev_encoder``
    when given (same image features; e.g. :meth:`VanillaBEVEncoder.at_grid` for a finer pose BEV)."""
    if not model.is_bev or not want_bev:
        return dict(model(batch))
    out = model.outputs(batch, keep_bev=True, bev_encoder=bev_encoder)  # the model's forward (precision included)
    return {"descriptor": out["descriptor"], "polar_bev": out["polar_bev"], "bev": out["bev"]}
