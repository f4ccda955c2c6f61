"""The on-disk map store (format 2): a map of 10^3..10^6 places streamed to disk in batches.

A map folder holds::

    map.json                  metadata, model fingerprint, file names and hashes; written LAST (the commit)
    places-<token>.npz        positions (N, 2) m, yaws (N,) rad, frame_ids, frames; polar / BEV side arrays
    index-<token>/            the descriptor index (:class:`~bevpr.inference.index.MapIndex`: vectors + FAISS)
    bev-<token>.f16           optional compact BEV per place, (N, *bev_shape) float16, memory-mapped on load

Every file of a save carries a fresh token and ``map.json`` is replaced by a rename only once all are
written, so a save that fails half-way leaves the previous map readable; the previous map's files are
deleted after the commit. Building (:func:`write_map`) keeps one batch in memory (plus the index's
FAISS structure), so a map's size is bounded by disk, not RAM.

The compact BEV is what pose estimation reads for the candidates of a query: ``bev_bytes_per_place``
in ``map.json`` states its size (e.g. an 8-channel projection of a 32 x 32 Cartesian BEV in float16:
8 x 32 x 32 x 2 B = 16 KB a place).
"""

from __future__ import annotations

import hashlib
import io
import json
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevpr.inference.errors import LocalizeError
from bevpr.inference.index import IndexFileError, IndexSpec, MapIndex
from bevpr.inference.packing import DFTPacking

MAP_STORE_VERSION = 2
MAP_JSON = "map.json"


@dataclass
class MapBatch:
    """One batch of map places, arrays (B, ...) aligned.

    descriptors (B, D) float32; positions (B, 2) metres (map frame); yaws (B,) radians CCW from map +x;
    frame_ids (B,) int64 (the session's ``frame_id``); frames (B,) int64 (row of the session's frames
    table); bev: optional (B, ...) compact BEV of each place, stored float16.
    """

    descriptors: np.ndarray
    positions: np.ndarray
    yaws: np.ndarray
    frame_ids: np.ndarray
    frames: np.ndarray
    bev: np.ndarray | None = None


class MapDescriptors:
    """Read-only (N, D) view of a stored map's descriptors (unpacked from the index on access).

    ``shape``, ``len`` and row indexing work without reading the whole file; ``np.asarray`` unpacks all
    N rows (4 D bytes each: avoid on a million-place map)."""

    def __init__(self, index: MapIndex):
        self.index = index
        self.shape = (len(index), index.dim)
        self.dtype = np.dtype(np.float32)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, rows) -> np.ndarray:
        r = np.arange(len(self))[rows]
        return self.index.descriptors(np.atleast_1d(r)).reshape(*np.shape(r), self.shape[1])

    def __array__(self, dtype=None, copy=None):
        x = self.index.descriptors(np.arange(len(self)))
        return x if dtype is None else x.astype(dtype)


def _check_rows(b: MapBatch, start: int, source: str) -> None:
    n = len(b.descriptors)
    for key in ("positions", "yaws", "frame_ids", "frames") + (("bev",) if b.bev is not None else ()):
        a = np.asarray(getattr(b, key))
        if len(a) != n:
            raise ValueError(f"{source}: batch at row {start} has {n} descriptors but {len(a)} '{key}'")
        if key in ("positions", "yaws", "bev") and not np.isfinite(a.reshape(n, -1)).all():
            bad = np.flatnonzero(~np.isfinite(a.reshape(n, -1)).all(axis=1))
            raise ValueError(f"{source}: '{key}' row {start + int(bad[0])} is not finite (NaN or inf)")


def write_map(
    path: str | Path,
    batches: Iterable[MapBatch],
    header: dict,
    spec: IndexSpec | None = None,
    packing: DFTPacking | None = None,
    side_arrays: dict[str, np.ndarray] | Callable[[], dict[str, np.ndarray]] | None = None,
    total: int | None = None,
    progress: bool = True,
) -> Path:
    """Stream ``batches`` into a map folder at ``path`` (see the module docstring) and commit it.

    ``header``: session, region, dataset_root, fingerprint (model fingerprint: ``descriptor_dim`` is
    checked against the descriptors) and any extra metadata. ``side_arrays``: arrays saved in the npz
    (e.g. ``polar`` (N, C, R, S) float16, or a BEV projection's mean / basis), or a callable giving
    them once every batch has been consumed. Bad input (non-finite
    values, mismatched lengths, an empty map, descriptors of another width) is a ValueError naming the
    key and row; nothing of this save remains, and the previous map at ``path`` is kept."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tok = secrets.token_hex(4)
    names = {"places": f"places-{tok}.npz", "index": f"index-{tok}", "bev": f"bev-{tok}.f16"}
    source = f"map {path}"
    dim = (header.get("fingerprint") or {}).get("descriptor_dim")
    small: dict[str, list] = {k: [] for k in ("positions", "yaws", "frame_ids", "frames")}
    bev_state: dict = {"file": None, "shape": None, "n": 0}

    def descriptors() -> Iterator[np.ndarray]:
        n = 0
        for b in batches:
            _check_rows(b, n, source)
            for k in small:
                small[k].append(np.asarray(getattr(b, k)))
            if b.bev is not None:
                bev = np.asarray(b.bev, np.float16)
                if bev_state["file"] is None:
                    if n:
                        raise ValueError(f"{source}: 'bev' given from row {n} on, not for the first rows")
                    bev_state["file"], bev_state["shape"] = open(path / names["bev"], "wb"), bev.shape[1:]
                if bev.shape[1:] != bev_state["shape"]:
                    raise ValueError(f"{source}: 'bev' of shape {bev.shape[1:]} at row {n}, first {bev_state['shape']}")
                bev_state["file"].write(np.ascontiguousarray(bev).tobytes())
            elif bev_state["file"] is not None:
                raise ValueError(f"{source}: batch at row {n} has no 'bev' while earlier ones have")
            n += len(b.descriptors)
            yield b.descriptors

    try:  # the map this one replaces (its files are removed after the commit; a corrupt one is replaced)
        old = _read_json(path) if (path / MAP_JSON).is_file() else None
    except LocalizeError:
        old = None
    try:
        index = MapIndex.build(
            path / names["index"], descriptors(), spec, packing, dim=dim, total=total, progress=progress, source=source
        )
        if bev_state["file"] is not None:
            bev_state["file"].close()
        arrays = {k: np.concatenate(v) for k, v in small.items()}
        arrays["positions"] = arrays["positions"].astype(np.float64).reshape(-1, 2)
        arrays["yaws"] = arrays["yaws"].astype(np.float64)
        arrays.update((side_arrays() if callable(side_arrays) else side_arrays) or {})
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        data = buf.getvalue()
        (path / names["places"]).write_bytes(data)
        bev_shape = None if bev_state["shape"] is None else [len(index), *map(int, bev_state["shape"])]
        meta = {
            **{k: v for k, v in header.items() if k not in ("format_version", "files")},
            "format_version": MAP_STORE_VERSION,
            "num_frames": len(index),
            "files": {**names, "bev": names["bev"] if bev_shape else None},
            "places_sha1": hashlib.sha1(data).hexdigest(),
            "index_kind": index.meta["kind"],
            "descriptor_packing": index.meta["packing"],
            "bev_shape": bev_shape,
            "bev_bytes_per_place": int(np.prod(bev_shape[1:]) * 2) if bev_shape else 0,
            "polar_stored": "polar" in arrays,
        }
        _atomic_json(path / MAP_JSON, meta)
    except BaseException:
        if bev_state["file"] is not None:
            bev_state["file"].close()
        for name in names.values():
            shutil.rmtree(path / name, ignore_errors=True) if name.startswith("index-") else (path / name).unlink(
                missing_ok=True
            )
        raise
    _remove_old_files(path, old, keep=set(names.values()))
    return path


def _atomic_json(path: Path, obj: dict) -> None:
    from bevpr.data.format import atomic_write_bytes

    atomic_write_bytes(path, json.dumps(obj, indent=1, sort_keys=True).encode())


def _remove_old_files(path: Path, old: dict | None, keep: set[str]) -> None:
    if not old:
        return
    files = list((old.get("files") or {}).values()) if old.get("format_version") == MAP_STORE_VERSION else ["map.npz"]
    for name in files:
        if name and name not in keep and (path / name).exists():
            shutil.rmtree(path / name) if (path / name).is_dir() else (path / name).unlink()


def _read_json(path: Path) -> dict:
    jp = path / MAP_JSON
    try:
        meta = json.loads(jp.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LocalizeError(f"map {jp}: cannot be read as JSON ({e})") from e
    if not isinstance(meta, dict):
        raise LocalizeError(f"map {jp}: holds a {type(meta).__name__}, expected a JSON object")
    return meta


def read_map(path: str | Path, meta: dict) -> dict:
    """The parts of a format-2 map folder (``meta``: its map.json) -> dict of LocalizationMap fields."""
    path = Path(path)
    files = meta.get("files") or {}
    npz = path / str(files.get("places"))
    if not npz.is_file():
        raise LocalizeError(f"map {npz}: missing (listed in {path / MAP_JSON}); rebuild the map")
    data = npz.read_bytes()
    if hashlib.sha1(data).hexdigest() != meta.get("places_sha1"):
        raise LocalizeError(f"map {npz}: does not match {MAP_JSON} (sha1 differs); rebuild the map")
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    dim = (meta.get("fingerprint") or {}).get("descriptor_dim")
    try:
        index = MapIndex.load(path / str(files.get("index")), dim=dim)
    except IndexFileError as e:
        raise LocalizeError(f"map {path}: {e}") from e
    if len(index) != len(arrays["positions"]):
        raise LocalizeError(f"map {path}: the index holds {len(index)} places, {npz.name} {len(arrays['positions'])}")
    bev = None
    if meta.get("bev_shape"):
        bp, shape = path / str(files.get("bev")), tuple(meta["bev_shape"])
        if not bp.is_file() or bp.stat().st_size != int(np.prod(shape)) * 2:
            got = bp.stat().st_size if bp.is_file() else "missing"
            raise LocalizeError(f"map {bp}: expected {int(np.prod(shape)) * 2} bytes of float16 {shape}, found {got}")
        bev = np.memmap(bp, np.float16, "r", shape=shape)
    return {"arrays": arrays, "index": index, "bev": bev}
