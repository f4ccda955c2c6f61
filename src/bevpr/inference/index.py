"""Nearest-neighbour index of a map's descriptors, 10^3 to 10^6 places, with exact distances.

Three kinds (config group ``index=``, :class:`IndexSpec`):

- ``flat``: exact search (FAISS ``IndexFlatL2``); every vector in memory (4 D bytes a place).
- ``hnsw``: a FAISS HNSW graph; its vectors are stored ``flat`` (exact graph distances, 4 D bytes),
  ``sq8`` (1 byte a dimension) or ``pq`` (product quantized, ``pq_m`` bytes) besides the graph
  (about 8 ``hnsw_m`` bytes a place).
- ``ivf_pq``: an inverted file of ``nlist`` k-means cells (an HNSW over the centroids finds the
  ``nprobe`` nearest) holding ``pq_m``-byte product-quantized codes: the least memory.

Every kind returns a shortlist of ``rerank`` candidates, which is re-ranked by the exact L2 distance
to the full float32 vectors of the map's ``vectors-*.f32`` file: the returned distances are exact,
and approximation can only lose a neighbour that missed the shortlist. The shortlisted rows are read
with positional reads (:class:`bevpr.inference.rows.RowReader`), not through a memory map, so that
resident memory stays the index's own however large the map.

DFT descriptors (:mod:`bevpr.inference.packing`) are stored packed (144 of 256 entries a channel), with
identical distances. On disk (one folder): ``index.json`` (metadata; written last, by rename, so a
failed save leaves the previous index in place), ``vectors-<token>.f32`` (N x stored_dim float32) and,
except for ``flat``, ``index-<token>.faiss``.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import secrets
import time
from collections.abc import Iterable
from dataclasses import asdict
from pathlib import Path

import faiss
import numpy as np

from bevpr.inference.index_spec import IndexSpec, quiet_small_training, small_map_fallback
from bevpr.inference.packing import DFTPacking
from bevpr.inference.rows import RowReader

__all__ = ["IndexFileError", "IndexSpec", "MapIndex", "drop_resident_pages"]


INDEX_FORMAT_VERSION = 1
INDEX_JSON = "index.json"


class IndexFileError(ValueError):
    """An index folder is missing, incomplete, corrupt, or does not fit what it is used with."""


def _check_finite(x: np.ndarray, what: str, offset: int = 0) -> None:
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        raise ValueError(f"{what}: row {offset + int(np.flatnonzero(bad)[0])} is not finite (NaN or inf)")


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _sha1(path: Path, chunk: int = 1 << 24) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


def drop_resident_pages(arr: np.ndarray) -> None:
    """Unmap the resident pages of an ``np.memmap`` (they stay in the page cache: cheap to fault back)."""
    mm = getattr(arr, "_mmap", None)
    if mm is not None and hasattr(mm, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        mm.madvise(mmap.MADV_DONTNEED)


class MapIndex:
    """A built index (use :meth:`build` or :meth:`load`). ``search`` takes full descriptors (M, dim).

    Attributes:
        dim: descriptor dimension D of the model; stored_dim: after packing (= D without packing).
        spec: the :class:`IndexSpec`; packing: the :class:`DFTPacking` or None; meta: index.json contents.
    """

    def __init__(self, path: Path, meta: dict, vectors: np.ndarray, faiss_index):
        self.path, self.meta, self.vectors = Path(path), meta, vectors
        self.spec = IndexSpec(**meta["spec"])
        self.packing = DFTPacking.from_dict(meta.get("packing"))
        self.dim, self.stored_dim = int(meta["dim"]), int(meta["stored_dim"])
        self._faiss = faiss_index
        self._read = RowReader(vectors)  # re-ranking reads rows, maps nothing (bevpr.inference.rows)
        self.configure()

    def __len__(self) -> int:
        return int(self.meta["num_vectors"])

    def configure(self, **overrides) -> None:
        """Change search-time settings (rerank, ef_search, nprobe, threads; resident_budget_mb: no effect) in place."""
        for k, v in overrides.items():
            if k not in ("rerank", "ef_search", "nprobe", "threads", "resident_budget_mb"):
                raise ValueError(f"index: {k} is not a search-time setting")
            setattr(self.spec, k, v)
        if self.spec.threads:
            faiss.omp_set_num_threads(int(self.spec.threads))
        inner = faiss.downcast_index(self._faiss)
        if isinstance(inner, faiss.IndexHNSW):
            inner.hnsw.efSearch = int(self.spec.ef_search)
        if isinstance(inner, faiss.IndexIVF):
            inner.nprobe = int(self.spec.nprobe)
            faiss.downcast_index(inner.quantizer).hnsw.efSearch = max(64, 2 * int(self.spec.nprobe))

    # ------------------------------------------------------------------ build
    @classmethod
    def build(
        cls,
        path: str | Path,
        chunks: Iterable[np.ndarray],
        spec: IndexSpec | None = None,
        packing: DFTPacking | None = None,
        dim: int | None = None,
        total: int | None = None,
        progress: bool = True,
        source: str = "descriptors",
    ) -> MapIndex:
        """Stream (n_i, dim) float descriptor chunks into an index at ``path`` (a folder) and load it.

        Memory is bounded by one chunk plus the FAISS structure (and ``train_size`` training vectors):
        chunks are validated (finite, width ``dim``, DFT symmetry when packed) and written to the vector
        file, then FAISS is trained on a sample and filled chunk by chunk from that file. ``source``
        names the data in errors. Nothing is visible at ``path`` until index.json is renamed in place.
        """
        from tqdm.auto import tqdm

        spec = spec or IndexSpec()
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        token = secrets.token_hex(4)
        vec_path, fi_path = path / f"vectors-{token}.f32", path / f"index-{token}.faiss"
        t0 = time.perf_counter()
        h, n = hashlib.sha1(), 0
        bar = tqdm(total=total, unit="place", unit_scale=True, disable=not progress, desc=f"index {path.name}")
        try:
            with open(vec_path, "wb") as f, bar:
                for chunk in chunks:
                    x = np.asarray(chunk, np.float32)
                    bar.update(len(x))
                    dim = dim or (x.shape[1] if x.ndim == 2 else None)
                    if x.ndim != 2 or x.shape[1] != dim:
                        raise ValueError(f"{source}: expected (N, {dim}) descriptors, got a chunk of shape {x.shape}")
                    _check_finite(x, source, n)
                    if packing is not None:
                        packing.check(x, what=f"{source} (rows {n}..{n + len(x) - 1})")
                        x = packing.pack(x)
                    b = np.ascontiguousarray(x).tobytes()
                    f.write(b)
                    h.update(b)
                    n += len(x)
            if n == 0:
                raise ValueError(f"{source}: no descriptors; an index needs at least one map place")
            stored = packing.packed_dim if packing is not None else dim
            vecs = np.memmap(vec_path, np.float32, "r", shape=(n, stored))
            spec = small_map_fallback(spec, n)
            index = cls._faiss_from_vectors(spec, vecs, fit=True)
            if spec.kind != "flat":
                _atomic_write(fi_path, lambda p: faiss.write_index(index, str(p)))
            meta = {
                "format_version": INDEX_FORMAT_VERSION,
                "kind": spec.kind,
                "factory": spec.factory(stored, n),
                "spec": asdict(spec),
                "packing": packing.to_dict() if packing is not None else None,
                "dim": int(dim),
                "stored_dim": int(stored),
                "num_vectors": int(n),
                "vectors_file": vec_path.name,
                "vectors_sha1": h.hexdigest(),
                "index_file": fi_path.name if spec.kind != "flat" else None,
                "index_sha1": _sha1(fi_path) if spec.kind != "flat" else None,
                "build_seconds": round(time.perf_counter() - t0, 3),
            }
            try:  # the index this one replaces (a corrupt one is simply replaced)
                old = _read_meta(path) if (path / INDEX_JSON).is_file() else None
            except IndexFileError:
                old = None
            _atomic_write(path / INDEX_JSON, lambda p: p.write_text(json.dumps(meta, indent=1)))
        except BaseException:
            vec_path.unlink(missing_ok=True)
            fi_path.unlink(missing_ok=True)
            raise
        if old:  # the previous index's files are no longer referenced
            for key in ("vectors_file", "index_file"):
                if old.get(key) and old[key] not in (meta["vectors_file"], meta["index_file"]):
                    (path / old[key]).unlink(missing_ok=True)
        return cls(path, meta, vecs, index)

    @staticmethod
    def _faiss_from_vectors(spec: IndexSpec, vecs: np.ndarray, fit: bool):
        n, d = vecs.shape
        if spec.threads:
            faiss.omp_set_num_threads(int(spec.threads))
        index = faiss.index_factory(d, spec.factory(d, n), faiss.METRIC_L2)
        if isinstance(index, faiss.IndexHNSW):
            index.hnsw.efConstruction = int(spec.ef_construction)
        for part in (index, getattr(index, "storage", None)):
            # the factory turns on polysemous training for 8-bit PQ: minutes of CPU, of no use to re-ranking
            part = faiss.downcast_index(part) if part is not None else None
            if part is not None and hasattr(part, "do_polysemous_training"):
                part.do_polysemous_training = False
        if fit and not index.is_trained:
            rows = np.sort(np.random.default_rng(0).choice(n, min(n, spec.train_size), replace=False))
            quiet_small_training(index, len(rows))
            sample = np.ascontiguousarray(vecs[rows])
            drop_resident_pages(vecs)  # the scattered sample touched most pages of the file
            index.train(sample)
            del sample
        for s in range(0, n, spec.chunk_size):
            index.add(np.ascontiguousarray(vecs[s : s + spec.chunk_size]))
            drop_resident_pages(vecs)
        return index

    # ------------------------------------------------------------------ load
    @classmethod
    def load(cls, path: str | Path, dim: int | None = None, verify: bool = False) -> MapIndex:
        """Open an index folder. ``dim``: the descriptor dimension it must have (e.g. the model's).

        Checks the metadata, the file sizes and the FAISS file's sha1 (``verify``: the vector file's too,
        a full read); any problem is an :class:`IndexFileError` naming the file."""
        path = Path(path)
        meta = _read_meta(path)
        if dim is not None and int(meta["dim"]) != int(dim):
            raise IndexFileError(
                f"index {path / INDEX_JSON}: holds {meta['dim']}-d descriptors, the model gives {dim}-d; "
                "rebuild the map with this model"
            )
        vec_path = path / meta["vectors_file"]
        want = int(meta["num_vectors"]) * int(meta["stored_dim"]) * 4
        if not vec_path.is_file() or vec_path.stat().st_size != want:
            got = vec_path.stat().st_size if vec_path.is_file() else "missing"
            raise IndexFileError(f"index {vec_path}: expected {want} bytes of float32 vectors, found {got}")
        if verify and _sha1(vec_path) != meta["vectors_sha1"]:
            raise IndexFileError(f"index {vec_path}: sha1 differs from {INDEX_JSON} (corrupt); rebuild the index")
        vecs = np.memmap(vec_path, np.float32, "r", shape=(int(meta["num_vectors"]), int(meta["stored_dim"])))
        spec = IndexSpec(**meta["spec"])
        if meta["kind"] == "flat":
            index = cls._faiss_from_vectors(spec, vecs, fit=False)
        else:
            fi = path / str(meta["index_file"])
            if not fi.is_file() or _sha1(fi) != meta["index_sha1"]:
                raise IndexFileError(f"index {fi}: missing or its sha1 differs from {INDEX_JSON}; rebuild the index")
            try:
                index = faiss.read_index(str(fi))
            except RuntimeError as e:
                raise IndexFileError(f"index {fi}: FAISS cannot read it ({str(e).splitlines()[0]})") from e
        if index.ntotal != len(vecs) or index.d != vecs.shape[1]:
            raise IndexFileError(f"index {path}: FAISS holds {index.ntotal}x{index.d}, vectors {vecs.shape}")
        return cls(path, meta, vecs, index)

    # ------------------------------------------------------------------ search
    def prepare_queries(self, queries: np.ndarray) -> np.ndarray:
        """(M, dim) descriptors -> (M, stored_dim) float32, validated (finite) and packed."""
        q = np.asarray(queries, np.float32)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"index {self.path}: queries must be (M, {self.dim}) descriptors, got {q.shape}")
        _check_finite(q, "query descriptors")
        return np.ascontiguousarray(self.packing.pack(q) if self.packing is not None else q)

    def shortlist(self, q: np.ndarray, size: int) -> np.ndarray:
        """(M, stored_dim) prepared queries -> (M, size) candidate rows from FAISS (-1 where fewer)."""
        return self._faiss.search(q, int(min(size, len(self))))[1]

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-k of (M, dim) descriptors -> exact L2 distances (M, k) float32 (not squared), rows (M, k) int64.

        Ties are broken by row. Rows missing from a short shortlist (rare: IVF with few probes) are -1
        with distance inf."""
        q = self.prepare_queries(queries)
        k = int(min(k, len(self)))
        cand = self.shortlist(q, max(k, int(self.spec.rerank)))
        return self.rerank(q, cand, k)

    def rerank(self, q: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact re-ranking of candidate rows (M, L) against the memory-mapped vectors -> top k."""
        cand = np.sort(np.where(cand < 0, np.iinfo(np.int64).max, cand), axis=1)  # row order: ties by row
        valid = cand != np.iinfo(np.int64).max
        rows = np.where(valid, cand, 0)
        x = self._read(rows).reshape(*rows.shape, self.stored_dim)
        d = np.sqrt(np.square(x - q[:, None, :]).sum(-1, dtype=np.float64)).astype(np.float32)
        d[~valid] = np.inf
        order = np.argsort(d, axis=1, kind="stable")[:, :k]
        idx = np.take_along_axis(np.where(valid, cand, -1), order, axis=1)
        return np.take_along_axis(d, order, axis=1), idx

    def descriptors(self, rows: np.ndarray) -> np.ndarray:
        """Full (len(rows), dim) float32 descriptors of map rows (unpacked when packed)."""
        x = self._read(rows).astype(np.float32, copy=False)
        return self.packing.unpack(x) if self.packing is not None else x


def _read_meta(path: Path) -> dict:
    jp = path / INDEX_JSON
    if not jp.is_file():
        found = sorted(p.name for p in path.iterdir()) if path.is_dir() else "no such folder"
        raise IndexFileError(f"index {jp}: missing (written last by MapIndex.build); found {found}")
    try:
        meta = json.loads(jp.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IndexFileError(f"index {jp}: not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format_version") != INDEX_FORMAT_VERSION:
        got = meta.get("format_version") if isinstance(meta, dict) else type(meta).__name__
        raise IndexFileError(f"index {jp}: format_version {got}, expected {INDEX_FORMAT_VERSION}")
    missing = [k for k in ("kind", "spec", "dim", "stored_dim", "num_vectors", "vectors_file") if k not in meta]
    if missing:
        raise IndexFileError(f"index {jp}: lacks the key(s) {missing}")
    return meta
