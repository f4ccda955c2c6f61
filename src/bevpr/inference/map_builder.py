"""Building a :class:`~bevpr.inference.map.LocalizationMap` from a database session, in batches.

Per frame the map keeps the descriptor, the pose, the frame id and, for BEV models, either

- the Cartesian BEV projected on its leading principal channels (``bev_dims``, float16; what metric
  pose estimation correlates; 16 KB a place at 8 x 32 x 32), the projection fitted on the first
  ``fit_frames`` frames and applied to every batch as it comes (bounded memory), and/or
- the polar BEV (float16, C x R x S x 2 bytes, 1.2 MB at 128 x 40 x 120) for the retrieval-only
  heading (``polar="store"``; ``"auto"``: when the total fits ``max_polar_bytes``; ``"recompute"``:
  none, the candidates are re-embedded from the dataset when needed).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.errors import LocalizeError
from bevpr.inference.map import LocalizationMap

log = logging.getLogger(__name__)


def build_map(
    loc,
    dataset_root: str | Path,
    session: str,
    region: str | None = None,
    polar: str = "auto",
    batch_size: int = 16,
    num_workers: int = 0,
    max_polar_bytes: int = 1 << 30,
    store_bev: bool | None = None,
    bev_dims: int = 8,
    fit_frames: int = 128,
) -> LocalizationMap:
    """Embed the frames of ``session`` (of ``region``, or all) with the localizer ``loc``'s model.

    ``store_bev``: keep projected Cartesian BEVs (default: when ``loc`` estimates metric poses).
    """
    if polar not in ("auto", "store", "recompute"):
        raise ValueError(f"build_map: polar must be 'auto', 'store' or 'recompute', got '{polar}'")
    ds = loc.dataset(dataset_root, session, region)
    N = len(ds)
    store_bev = bool(loc.is_bev and (loc.pose is not None if store_bev is None else store_bev))
    store_polar = None if (loc.is_bev and polar == "auto") else (loc.is_bev and polar == "store")
    descs, polars, bevs, pending = [], [], [], []
    proj: BEVProjection | None = None

    def flush(final: bool) -> None:
        nonlocal proj, pending
        if not pending or (proj is None and not final and sum(len(b) for b in pending) < fit_frames):
            return
        raw = torch.cat(pending)
        if proj is None:
            proj = BEVProjection.fit(raw, bev_dims)
        bevs.append(proj.project(raw).to(torch.float16).cpu().numpy())
        pending = []

    for batch in loc._loader(ds, batch_size, num_workers):
        out = loc.embed(batch, want_bev=store_bev)
        desc = out["descriptor"].cpu().numpy()
        if not np.isfinite(desc).all():
            raise LocalizeError(
                f"build_map: the model gave non-finite descriptors for {dataset_root}/{session} frames "
                f"{np.asarray(batch['index'])[~np.isfinite(desc).all(1)].tolist()[:5]} (corrupt images or weights?)"
            )
        descs.append(desc)
        if store_polar is None:  # auto: decided on the first batch from the measured polar BEV size
            store_polar = N * out["polar_bev"][0].numel() * 2 <= max_polar_bytes
        if store_polar:
            polars.append(out["polar_bev"].to(torch.float16).cpu().numpy())
        if store_bev:
            pending.append(out["bev"].float().cpu())
            flush(final=False)
    if store_bev:
        flush(final=True)
    descriptors = np.concatenate(descs).astype(np.float32) if descs else np.zeros((0, loc.descriptor_dim()), np.float32)
    fp = loc.fingerprint()
    if descriptors.shape[1] != fp["descriptor_dim"]:
        raise LocalizeError(
            f"build_map: the model gives {descriptors.shape[1]}-d descriptors, expected {fp['descriptor_dim']}"
        )
    sess = ds.split.sessions[0]
    m = LocalizationMap(
        descriptors=descriptors,
        positions=ds.split.xy.copy(),
        yaws=ds.split.yaw.copy(),
        frame_ids=np.array([sess.frames[i].frame_id for i in ds.split.frame], np.int64),
        frames=ds.split.frame.copy(),
        session=session,
        region=region,
        dataset_root=str(Path(dataset_root).resolve()),
        fingerprint=fp,
        polar=np.concatenate(polars) if store_polar else None,
        bev=np.concatenate(bevs) if store_bev else None,
        bev_projection=proj,
        meta={"checkpoint": loc.checkpoint_path, "bev_range_m": loc.bev_range},
    )
    m.validate(f"map of {dataset_root}/{session}")
    log.info(
        "map: %d frames of %s/%s (region %s), D=%d, BEVs %s, polar BEVs %s",
        N,
        dataset_root,
        session,
        region,
        descriptors.shape[1],
        f"{proj.dims} channels ({100 * proj.explained:.1f}% of the variance)" if proj else "not kept",
        "stored" if store_polar else "not stored",
    )
    return m, ds
