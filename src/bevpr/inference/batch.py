"""Query batches for the localizer: a single sample gets a batch dimension; unusable input is refused."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from bevpr.data import keys
from bevpr.inference.errors import LocalizeError


def as_batch(sample_or_batch: Mapping) -> dict:
    """A single sample (``images`` (V, 3, H, W) / ``panorama`` (3, Hp, Wp)) gets a batch dimension;
    a batch is returned as is."""
    b = dict(sample_or_batch)
    single = (keys.IMAGES in b and b[keys.IMAGES].dim() == 4) or (
        keys.IMAGES not in b and keys.PANORAMA in b and b[keys.PANORAMA].dim() == 3
    )
    if single:
        b = {k: (v.unsqueeze(0) if torch.is_tensor(v) else [v]) for k, v in b.items()}
    return b


def check_batch(batch: Mapping, is_bev: bool, needs_lidar: bool) -> None:
    """Refuse a batch the model cannot use, naming the key: missing inputs, no valid camera."""
    need = (keys.IMAGES, keys.INTRINSICS, keys.T_BODY_CAM, keys.IMAGE_VALID) if is_bev else (keys.PANORAMA,)
    if needs_lidar:
        need = (*need, keys.POINTS, keys.POINTS_VALID)
    missing = [k for k in need if k not in batch]
    if missing:
        raise LocalizeError(
            f"localize: the batch lacks {missing}; this {'BEV' if is_bev else 'panorama'} model needs "
            f"{list(need)} (build query samples with Localizer.dataset)"
        )
    if is_bev:
        valid = torch.as_tensor(batch[keys.IMAGE_VALID]).reshape(len(batch[keys.IMAGES]), -1)
        none = torch.nonzero(~valid.any(dim=1)).flatten().tolist()
        if none:
            raise LocalizeError(
                f"localize: batch rows {none[:5]} have no usable camera ('{keys.IMAGE_VALID}' all false): the "
                "BEV model needs at least one calibrated camera image per query"
            )
