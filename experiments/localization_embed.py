"""Resumable embedding cache of the localization results: one file per (session, region).

    python experiments/localization_embed.py --checkpoint CKPT --sessions db:val db:test query:val query:test night:test ...

Each ``SESSION:REGION`` is embedded once with the checkpoint's model (batches of 16, no augmentation)
and saved to ``<cache>/<checkpoint sha1>/<session>-<region>.pt`` (temp file + rename, so an interrupted
run leaves no half-written entry and a rerun continues with the missing ones):

- ``descriptor`` (N, D) float32, ``bev`` (N, C, X, Y) float16 (the localizer's pose BEV, all channels: the
  visual Cartesian BEV, or with ``pose.bev_source=lidar`` the scan's raster);
- ``frames`` (N,) frame indices of the session, ``xy`` (N, 2) metres, ``yaw`` (N,) radians,
  ``timestamps_us`` (N,) (ground truth and time stamps of the rendered frames);
- ``cpu_s_per_frame``: process CPU seconds of the forward passes per frame (``--threads`` torch threads);
- ``root``: the dataset view read.

The dataset root of each entry is found through :func:`bevpr.data.synthetic.ensure_synthetic` with the
checkpoint's data config (a session that is not rendered yet is rendered first, for that region only).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from bevpr.inference import Localizer

DEFAULT_CACHE = Path(os.environ.get("BEVPR_LOC_CACHE", "/work/runs/loc/embeddings"))


def checkpoint_sha1(path: str | Path) -> str:
    """First 16 hex digits of the checkpoint file's SHA-1 (names the cache folder)."""
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def dataset_root(loc: Localizer, session: str, region: str) -> Path:
    """The rendered view holding ``db`` and ``session`` over ``region`` (rendering what is missing)."""
    from bevpr.data.synthetic import ensure_synthetic

    data = OmegaConf.to_container(OmegaConf.create(loc.cfg["data"]), resolve=True)
    sessions = ["db"] if session == "db" else ["db", session]
    return Path(ensure_synthetic(data, sessions=sessions, regions=[region], workers=1))


def embed(loc: Localizer, root: Path, session: str, region: str, batch_size: int = 16) -> dict:
    """Descriptors and Cartesian BEVs of one session's region (see the module docstring)."""
    ds = loc.dataset(root, session, region)
    desc, bev, cpu = [], [], 0.0
    for batch in loc._loader(ds, batch_size, 0):
        t = time.process_time()
        out = loc.embed(batch, want_bev=True)
        cpu += time.process_time() - t
        desc.append(out["descriptor"].float().cpu())
        bev.append(out["bev"].to(torch.float16).cpu())
    sess = ds.split.sessions[0]
    return {
        "descriptor": torch.cat(desc),
        "bev": torch.cat(bev),
        "frames": torch.from_numpy(ds.split.frame.astype(np.int64)),
        "frame_ids": torch.tensor([sess.frames[i].frame_id for i in ds.split.frame], dtype=torch.int64),
        "xy": torch.from_numpy(ds.split.xy.astype(np.float64)),
        "yaw": torch.from_numpy(ds.split.yaw.astype(np.float64)),
        "timestamps_us": torch.from_numpy(np.asarray(sess.timestamps_us[ds.split.frame], np.int64)),
        "cpu_s_per_frame": cpu / max(len(ds), 1),
        "threads": torch.get_num_threads(),
        "root": str(root),
        "session": session,
        "region": region,
    }


def cache_for(cache: Path, pose_grid: int | None, bev_source: str = "image") -> Path:
    """The cache folder of embeddings whose BEVs are on ``pose.bev_grid_size`` cells (None: the model's grid),
    from ``pose.bev_source`` (``image``: the visual BEV; ``lidar``: the scan's raster)."""
    if bev_source == "lidar":
        return Path(cache) / f"lidar_grid{pose_grid or 'model'}"
    return Path(cache) if pose_grid is None else Path(cache) / f"pose_grid{pose_grid}"


def entry_path(cache: Path, sha: str, session: str, region: str) -> Path:
    return cache / sha / f"{session}-{region}.pt"


def load_or_embed(loc: Localizer, sha: str, session: str, region: str, cache: Path = DEFAULT_CACHE) -> dict:
    """The cached entry of ``session:region``, embedding (and saving) it first when missing."""
    p = entry_path(cache, sha, session, region)
    if p.is_file():
        return torch.load(p, weights_only=False)
    t0 = time.time()
    e = embed(loc, dataset_root(loc, session, region), session, region)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(f".tmp{os.getpid()}")
    torch.save(e, tmp)
    os.replace(tmp, p)
    print(
        f"{session}:{region}: {len(e['descriptor'])} frames, {1e3 * e['cpu_s_per_frame']:.1f} CPU-ms a frame, "
        f"{time.time() - t0:.0f} s wall -> {p}",
        flush=True,
    )
    return e


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--sessions", nargs="+", required=True, help="SESSION:REGION entries, e.g. query:test")
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.set_grad_enabled(False)
    loc = Localizer.from_checkpoint(a.checkpoint)
    sha = checkpoint_sha1(loc.checkpoint_path)
    for item in a.sessions:
        session, region = item.split(":")
        load_or_embed(loc, sha, session, region, Path(a.cache))


if __name__ == "__main__":
    main()
