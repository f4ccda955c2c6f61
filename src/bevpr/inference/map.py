"""A localization map: embedded database frames (descriptors, poses, frame ids, optional BEVs) on disk.

Saved maps use the streamed store of :mod:`bevpr.inference.map_store` (``map.json`` written last, the
descriptors in a :class:`~bevpr.inference.index.MapIndex` of the chosen kind, places in an npz, an
optional compact BEV per place memory-mapped). Maps of the first format (``map.npz`` + ``map.json``)
still load.
"""

from __future__ import annotations

import hashlib
import io
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.errors import LocalizeError
from bevpr.inference.index import IndexSpec, MapIndex
from bevpr.inference.map_store import MAP_STORE_VERSION, MapBatch, MapDescriptors, read_map, write_map
from bevpr.inference.packing import DFTPacking

MAP_FORMAT_VERSION = 1
MAP_NPZ = "map.npz"
MAP_JSON = "map.json"
_META_KEYS = (  # the json's own keys; anything else is carried in LocalizationMap.meta
    "format_version",
    "session",
    "region",
    "dataset_root",
    "num_frames",
    "polar_stored",
    "fingerprint",
    "npz_sha1",
    "files",
    "places_sha1",
    "bev_shape",
)


def bev_projection_arrays(proj: BEVProjection) -> dict[str, np.ndarray]:
    """A BEV projection as npz arrays (``bev_mean`` (C,), ``bev_basis`` (C, d), ``bev_explained`` ())."""
    return {
        "bev_mean": proj.mean.astype(np.float32),
        "bev_basis": proj.basis.astype(np.float32),
        "bev_explained": np.float64(proj.explained),
    }


def bev_projection_from_arrays(arrays: dict, meta: dict) -> BEVProjection | None:
    """Pops the projection's arrays (see :func:`bev_projection_arrays`) -> BEVProjection, or None."""
    if "bev_mean" not in arrays:
        return None
    explained = arrays.pop("bev_explained", meta.get("bev_explained_variance", 1.0))
    return BEVProjection(arrays.pop("bev_mean"), arrays.pop("bev_basis"), float(explained))


@dataclass
class LocalizationMap:
    """Embedded database frames. Arrays (N, ...) aligned.

    Attributes:
        descriptors: (N, D) float32, L2-normalized.
        positions: (N, 2) float64, map x, y of each frame's body origin, metres.
        yaws: (N,) float64, radians CCW from map +x.
        frame_ids: (N,) int64, the session's ``frame_id``.
        frames: (N,) int64, row of the session's frames table.
        polar: (N, C, R, S) float16 polar BEVs when stored, else None (recomputed from
            ``dataset_root`` / ``session`` / ``frames`` for the candidates only).
        bev: (N, d, X, Y) float16 Cartesian BEVs projected by ``bev_projection`` (for metric pose; 16 KB a
            place at 8 x 32 x 32), memory-mapped when loaded, or None.
        index_spec: how :attr:`index` searches (:class:`~bevpr.inference.index.IndexSpec`; None: exact flat).
        packing: lossless DFT descriptor packing the index stores (``packing_for_model``), or None.
        descriptors of a loaded map are a :class:`~bevpr.inference.map_store.MapDescriptors` view.
    """

    descriptors: np.ndarray
    positions: np.ndarray
    yaws: np.ndarray
    frame_ids: np.ndarray
    frames: np.ndarray
    session: str
    region: str | None
    dataset_root: str
    fingerprint: dict
    polar: np.ndarray | None = None
    bev: np.ndarray | None = None
    bev_projection: BEVProjection | None = None
    meta: dict = field(default_factory=dict)
    index_spec: IndexSpec | None = None
    packing: DFTPacking | None = None
    side_arrays: dict = field(default_factory=dict)
    _index: MapIndex | None = field(default=None, repr=False)
    _tmp: Any = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def index(self) -> MapIndex:
        """The search index (``search(queries (M, D), k) -> exact L2 distances (M, k), rows (M, k)``); for a
        map not loaded from disk it is built on first use into a temporary folder."""
        if self._index is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="bevpr-map-index-")
            chunks = (self.descriptors[s : s + 65536] for s in range(0, len(self), 65536))
            self._index = MapIndex.build(self._tmp.name, chunks, self.index_spec, self.packing, progress=False)
        return self._index

    def save(self, path: str | Path, progress: bool = False) -> Path:
        """Write the map folder (:func:`~bevpr.inference.map_store.write_map`; ``map.json`` last, the previous
        map kept until then)."""
        self.validate(f"map {path}")  # refused before anything is written
        n, step = len(self), 65536
        batches = (
            MapBatch(
                np.asarray(self.descriptors[s : s + step], np.float32),
                self.positions[s : s + step],
                self.yaws[s : s + step],
                self.frame_ids[s : s + step],
                self.frames[s : s + step],
                None if self.bev is None else self.bev[s : s + step],
            )
            for s in range(0, n, step)
        )
        side = dict(self.side_arrays)
        if self.polar is not None:
            side["polar"] = self.polar.astype(np.float16)
        if self.bev_projection is not None:
            side.update(bev_projection_arrays(self.bev_projection))
        header = {
            "session": self.session,
            "region": self.region,
            "dataset_root": self.dataset_root,
            "fingerprint": self.fingerprint,
            **{k: v for k, v in self.meta.items() if k not in _META_KEYS},
        }
        return write_map(path, batches, header, self.index_spec, self.packing, side, total=n, progress=progress)

    @classmethod
    def load(cls, path: str | Path) -> LocalizationMap:
        """Read a map written by :meth:`save`; a missing, incomplete, empty or corrupt map is a clear error."""
        path = Path(path)
        jp, npz = path / MAP_JSON, path / MAP_NPZ
        if not jp.is_file() or (not npz.is_file() and not any(path.glob("places-*.npz"))):
            found = sorted(p.name for p in path.iterdir()) if path.is_dir() else "no such folder"
            raise LocalizeError(
                f"map {path}: expected {MAP_NPZ} and {MAP_JSON} in this folder (written by Localizer.save_map); "
                f"found {found}"
            )
        try:
            meta = json.loads(jp.read_text())
        except json.JSONDecodeError as e:
            raise LocalizeError(f"map {jp}: not valid JSON ({e})") from e
        if meta.get("format_version") == MAP_STORE_VERSION:
            return cls._load_store(path, meta)
        if meta.get("format_version") != MAP_FORMAT_VERSION:
            raise LocalizeError(
                f"map {jp}: format_version {meta.get('format_version')}, expected {MAP_STORE_VERSION} "
                f"(or {MAP_FORMAT_VERSION})"
            )
        data = npz.read_bytes()
        if hashlib.sha1(data).hexdigest() != meta.get("npz_sha1"):
            raise LocalizeError(f"map {npz}: does not match {MAP_JSON} (sha1 differs); rebuild the map")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        m = cls(
            descriptors=arrays["descriptors"],
            positions=arrays["positions"],
            yaws=arrays["yaws"],
            frame_ids=arrays["frame_ids"],
            frames=arrays["frames"],
            session=meta["session"],
            region=meta["region"],
            dataset_root=meta["dataset_root"],
            fingerprint=meta["fingerprint"],
            polar=arrays.get("polar"),
            bev=arrays.get("bev"),
            bev_projection=bev_projection_from_arrays(arrays, meta) if "bev" in arrays else None,
            meta={k: v for k, v in meta.items() if k not in _META_KEYS},
        )
        m.validate(str(npz))
        return m

    @classmethod
    def _load_store(cls, path: Path, meta: dict) -> LocalizationMap:
        parts = read_map(path, meta)
        arrays, index = parts["arrays"], parts["index"]
        m = cls(
            descriptors=MapDescriptors(index),
            positions=arrays.pop("positions"),
            yaws=arrays.pop("yaws"),
            frame_ids=arrays.pop("frame_ids"),
            frames=arrays.pop("frames"),
            session=meta["session"],
            region=meta["region"],
            dataset_root=meta["dataset_root"],
            fingerprint=meta["fingerprint"],
            polar=arrays.pop("polar", None),
            meta={k: v for k, v in meta.items() if k not in _META_KEYS},
            bev=parts["bev"],
            bev_projection=bev_projection_from_arrays(arrays, meta),
            index_spec=index.spec,
            packing=index.packing,
            side_arrays=arrays,
            _index=index,
        )
        m.validate(f"map {path}")
        return m

    def validate(self, source: str = "map") -> None:
        """Refuse an empty map or one with non-finite descriptors or poses (names ``source`` and the key)."""
        if len(self) == 0:
            raise LocalizeError(f"{source}: the map is empty (0 frames); build it from a session with frames")
        for key in ("descriptors", "positions", "yaws"):
            a = getattr(self, key)
            if isinstance(a, MapDescriptors):  # checked finite when the index was built
                continue
            if not np.isfinite(a).all():
                bad = np.flatnonzero(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))
                raise LocalizeError(
                    f"{source}: '{key}' has non-finite values in {len(bad)} rows (first {bad[:5].tolist()})"
                )
