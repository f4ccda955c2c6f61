"""Building a :class:`~bevpr.inference.map.LocalizationMap` from a database session, in batches.

Per frame the map keeps the descriptor, the pose, the frame id and, for BEV models, either

- the Cartesian BEV projected on its leading principal channels (``bev_dims``, float16; what metric
  pose estimation correlates; 16 KB a place at 8 x 32 x 32), the projection fitted on the first
  ``fit_frames`` frames and applied to every batch as it comes (bounded memory), and/or
- the polar BEV (float16, C x R x S x 2 bytes, 1.2 MB at 128 x 40 x 120) for the retrieval-only
  heading (``polar="store"``; ``"auto"``: when the total fits ``max_polar_bytes``; ``"recompute"``:
  none, the candidates are re-embedded from the dataset when needed).

With ``path`` the map is streamed to disk batch by batch (:func:`~bevpr.inference.map_store.write_map`:
memory is one batch, the index and the stored polar BEVs, if any) and loaded back memory-mapped;
without it, it is assembled in memory (maps up to ~10^5 places). ``index`` chooses the search index.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from bevpr.errors import ConfigError
from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.errors import LocalizeError
from bevpr.inference.index import IndexSpec
from bevpr.inference.map import LocalizationMap, bev_projection_arrays
from bevpr.inference.map_store import MapBatch, write_map
from bevpr.inference.packing import packing_for_model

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
    index: IndexSpec | None = None,
    path: str | Path | None = None,
    progress: bool = False,
) -> tuple[LocalizationMap, object]:
    """Embed the frames of ``session`` (of ``region``, or all) with the localizer ``loc``'s model
    -> (map, its PlaceDataset).

    ``store_bev``: keep projected Cartesian BEVs (default: when ``loc`` estimates metric poses).
    ``path``: stream the map into this folder (the previous map there is kept until the new one is
    complete). ``index``: the index kind and settings (None: exact flat); DFT descriptors are packed.
    """
    if polar not in ("auto", "store", "recompute"):
        raise ConfigError(f"build_map: polar (map.polar) must be 'auto', 'store' or 'recompute', got '{polar}'")
    ds = loc.dataset(dataset_root, session, region)
    N = len(ds)
    split, sess = ds.split, ds.split.sessions[0]
    frame_ids = np.array([sess.frames[i].frame_id for i in split.frame], np.int64)
    store_bev = bool(loc.is_bev and (loc.pose is not None if store_bev is None else store_bev))
    st: dict = {"polar": None if (loc.is_bev and polar == "auto") else (loc.is_bev and polar == "store")}
    st.update(polars=[], proj=None)
    fp = loc.fingerprint()

    def place_batch(desc, s, e, bev=None) -> MapBatch:
        return MapBatch(desc, split.xy[s:e], split.yaw[s:e], frame_ids[s:e], split.frame[s:e], bev)

    def flush(pending: list) -> Iterator[MapBatch]:
        if st["proj"] is None:
            st["proj"] = BEVProjection.fit(torch.cat([p[3] for p in pending]), bev_dims)
        for desc, s, e, raw in pending:
            yield place_batch(desc, s, e, st["proj"].project(raw).to(torch.float16).cpu().numpy())
        pending.clear()

    def batches() -> Iterator[MapBatch]:
        pending, s = [], 0
        for batch in loc._loader(ds, batch_size, num_workers):
            out = loc.embed(batch, want_bev=store_bev)
            desc = out["descriptor"].cpu().numpy().astype(np.float32)
            if not np.isfinite(desc).all():
                raise LocalizeError(
                    f"build_map: the model gave non-finite descriptors for {dataset_root}/{session} frames "
                    f"{np.asarray(batch['index'])[~np.isfinite(desc).all(1)].tolist()[:5]} (corrupt images or weights?)"
                )
            if desc.shape[1] != fp["descriptor_dim"]:
                raise LocalizeError(
                    f"build_map: the model gives {desc.shape[1]}-d descriptors, expected {fp['descriptor_dim']}"
                )
            if st["polar"] is None:  # auto: decided on the first batch from the measured polar BEV size
                st["polar"] = N * out["polar_bev"][0].numel() * 2 <= max_polar_bytes
            if st["polar"]:
                st["polars"].append(out["polar_bev"].to(torch.float16).cpu().numpy())
            e = s + len(desc)
            if not store_bev:
                yield place_batch(desc, s, e)
            else:
                pending.append((desc, s, e, out["bev"].float().cpu()))
                if st["proj"] is not None or e >= fit_frames:  # the projection is fitted on the first frames
                    yield from flush(pending)
            s = e
        if pending:
            yield from flush(pending)

    def side_arrays() -> dict:
        side = bev_projection_arrays(st["proj"]) if st["proj"] is not None else {}
        if st["polar"]:
            side["polar"] = np.concatenate(st["polars"])
        return side

    meta = {
        "checkpoint": loc.checkpoint_path,
        "bev_range_m": loc.bev_range,
        "pose_bev_grid": loc.pose_grid_size,
        "pose_bev_source": loc.pose_bev_source,
    }
    packing = packing_for_model(loc.model)
    if path is not None:
        header = {"session": session, "region": region, "dataset_root": str(Path(dataset_root).resolve())}
        header.update(fingerprint=fp, **meta)
        write_map(path, batches(), header, index, packing, side_arrays, total=N, progress=progress)
        m = LocalizationMap.load(path)
    else:
        parts = list(batches())
        cat = lambda key: np.concatenate([getattr(b, key) for b in parts])  # noqa: E731
        side = side_arrays()
        m = LocalizationMap(
            descriptors=cat("descriptors"),
            positions=cat("positions"),
            yaws=cat("yaws"),
            frame_ids=cat("frame_ids"),
            frames=cat("frames"),
            session=session,
            region=region,
            dataset_root=str(Path(dataset_root).resolve()),
            fingerprint=fp,
            polar=side.get("polar"),
            bev=cat("bev") if store_bev else None,
            bev_projection=st["proj"],
            meta=meta,
            index_spec=index,
            packing=packing,
        )
        m.validate(f"map of {dataset_root}/{session}")
    proj = st["proj"]
    log.info(
        "map: %d frames of %s/%s (region %s), D=%d, BEVs %s, polar BEVs %s, index %s",
        N,
        dataset_root,
        session,
        region,
        fp["descriptor_dim"],
        f"{proj.dims} channels ({100 * proj.explained:.1f}% of the variance)" if proj else "not kept",
        "stored" if st["polar"] else "not stored",
        (index or IndexSpec()).kind,
    )
    return m, ds
