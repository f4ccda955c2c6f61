"""A localization map: embedded database frames (descriptors, poses, frame ids, optional BEVs) on disk.

``<path>/map.npz`` holds the arrays, ``<path>/map.json`` the metadata, the model fingerprint and the
npz's sha1; each is written atomically and the json last, so a folder without it is an incomplete map.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bevpr.data.format import atomic_write_bytes
from bevpr.evaluation.index import FlatL2Index
from bevpr.inference.errors import LocalizeError

MAP_FORMAT_VERSION = 1
MAP_NPZ = "map.npz"
MAP_JSON = "map.json"
_META_KEYS = (
    "format_version",
    "session",
    "region",
    "dataset_root",
    "num_frames",
    "polar_stored",
    "fingerprint",
    "npz_sha1",
)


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
    meta: dict = field(default_factory=dict)
    _index: FlatL2Index | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def index(self) -> FlatL2Index:
        if self._index is None:
            self._index = FlatL2Index(self.descriptors.shape[1])
            self._index.add(self.descriptors)
        return self._index

    def save(self, path: str | Path) -> Path:
        """Write ``<path>/map.npz`` then ``<path>/map.json`` (metadata, fingerprint, npz hash), atomically."""
        path = Path(path)
        buf = io.BytesIO()
        arrays = {
            "descriptors": self.descriptors.astype(np.float32),
            "positions": self.positions.astype(np.float64),
            "yaws": self.yaws.astype(np.float64),
            "frame_ids": self.frame_ids.astype(np.int64),
            "frames": self.frames.astype(np.int64),
        }
        if self.polar is not None:
            arrays["polar"] = self.polar.astype(np.float16)
        np.savez(buf, **arrays)
        data = buf.getvalue()
        atomic_write_bytes(path / MAP_NPZ, data)
        meta = {
            "format_version": MAP_FORMAT_VERSION,
            "session": self.session,
            "region": self.region,
            "dataset_root": self.dataset_root,
            "num_frames": len(self),
            "polar_stored": self.polar is not None,
            "fingerprint": self.fingerprint,
            "npz_sha1": hashlib.sha1(data).hexdigest(),
            **{k: v for k, v in self.meta.items() if k not in _META_KEYS},
        }
        atomic_write_bytes(path / MAP_JSON, json.dumps(meta, indent=1, sort_keys=True).encode())
        return path

    @classmethod
    def load(cls, path: str | Path) -> LocalizationMap:
        """Read a map written by :meth:`save`; a missing, incomplete, empty or corrupt map is a clear error."""
        path = Path(path)
        jp, npz = path / MAP_JSON, path / MAP_NPZ
        if not jp.is_file() or not npz.is_file():
            found = sorted(p.name for p in path.iterdir()) if path.is_dir() else "no such folder"
            raise LocalizeError(
                f"map {path}: expected {MAP_NPZ} and {MAP_JSON} in this folder (written by Localizer.save_map); "
                f"found {found}"
            )
        try:
            meta = json.loads(jp.read_text())
        except json.JSONDecodeError as e:
            raise LocalizeError(f"map {jp}: not valid JSON ({e})") from e
        if meta.get("format_version") != MAP_FORMAT_VERSION:
            raise LocalizeError(f"map {jp}: format_version {meta.get('format_version')}, expected {MAP_FORMAT_VERSION}")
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
            meta={k: v for k, v in meta.items() if k not in _META_KEYS},
        )
        m.validate(str(npz))
        return m

    def validate(self, source: str = "map") -> None:
        """Refuse an empty map or one with non-finite descriptors or poses (names ``source`` and the key)."""
        if len(self) == 0:
            raise LocalizeError(f"{source}: the map is empty (0 frames); build it from a session with frames")
        for key in ("descriptors", "positions", "yaws"):
            a = getattr(self, key)
            if not np.isfinite(a).all():
                bad = np.flatnonzero(~np.isfinite(a.reshape(len(a), -1)).all(axis=1))
                raise LocalizeError(
                    f"{source}: '{key}' has non-finite values in {len(bad)} rows (first {bad[:5].tolist()})"
                )
