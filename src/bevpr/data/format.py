"""The on-disk place-dataset format: every source (synthetic, NCLT, Oxford, your own rig) becomes this.

Layout of a dataset root::

    <root>/dataset.json               {"name", "format_version", "sessions": [...], "regions": {...}, ...}
    <root>/<session>/calibration.json {"cameras": [{"name", "K", "width", "height", "T_body_cam"}],
                                       "T_body_lidar"}
    <root>/<session>/frames.csv       frame_id, timestamp_us, x, y, z, qw, qx, qy, qz, region,
                                      image_<camera name>..., scan  (paths relative to the session dir)
    <root>/<session>/images/<camera>/<frame_id>.png|.jpg
    <root>/<session>/scans/<frame_id>.npy   float32 (N, 4) x, y, z, intensity in the body frame
    <root>/<session>/COMPLETE         written last: a session without it is incomplete

The image and scan files and the atomic writes are in :mod:`bevpr.data.files`, the calibration in
:mod:`bevpr.data.rig`; their names are re-exported here. Poses are ``T_map_body`` (metres, unit quaternion qw, qx, qy, qz). ``region`` is one of ``train``,
``val``, ``test`` or ``buffer``. Every file is written to a temporary name and renamed, and
``COMPLETE`` is written after everything else, so an interrupted write never reads as complete;
frame files already present can be skipped by a resumed conversion.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bevpr.data.files import (  # noqa: F401  (part of the format's API)
    atomic_write_bytes,
    atomic_write_text,
    encode_image,
    read_image,
    read_json,
    read_scan,
    write_image,
    write_scan,
)
from bevpr.data.rig import CameraCalibration, RigCalibration, calibration_from_json, read_calibration  # noqa: F401
from bevpr.errors import PlaceDatasetError
from bevpr.geometry.transforms import quat_to_matrix, yaw_of_quat

FORMAT_VERSION = 1
REGIONS = ("train", "val", "test", "buffer")
FRAME_COLUMNS = ("frame_id", "timestamp_us", "x", "y", "z", "qw", "qx", "qy", "qz", "region")
COMPLETE_MARKER = "COMPLETE"
QUAT_NORM_TOL = 1e-3


# --------------------------------------------------------------------------------------------- sessions
@dataclass(frozen=True)
class FrameRecord:
    """One row of a session's frames table. Paths are relative to the session directory."""

    frame_id: int
    timestamp_us: int
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    region: str
    images: dict[str, str]
    scan: str | None = None
    extras: dict[str, str] = field(default_factory=dict)


@dataclass
class Session:
    """A read, validated session. Arrays are aligned with ``frames``.

    Attributes:
        positions: (N, 3) float64 map positions, metres. ``xy`` is its first two columns.
        quaternions: (N, 4) unit quaternions of ``T_map_body``.
        yaw: (N,) heading, radians CCW from map +x.
        regions: (N,) str.
    """

    name: str
    root: Path
    calibration: RigCalibration
    frames: list[FrameRecord]
    positions: np.ndarray
    quaternions: np.ndarray
    yaw: np.ndarray
    regions: np.ndarray
    timestamps_us: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def xy(self) -> np.ndarray:
        return self.positions[:, :2]

    def image_path(self, i: int, camera: str) -> Path:
        return self.root / self.frames[i].images[camera]

    def scan_path(self, i: int) -> Path | None:
        s = self.frames[i].scan
        return None if s is None else self.root / s

    def load_images(self, i: int) -> list[np.ndarray]:
        """RGB uint8 images of frame ``i`` in the rig's camera order, sizes checked against calibration."""
        return [read_image(self.image_path(i, c.name), (c.width, c.height), c.name) for c in self.calibration.cameras]

    def load_scan(self, i: int) -> np.ndarray:
        p = self.scan_path(i)
        if p is None:
            raise PlaceDatasetError(f"{self.root / 'frames.csv'}: frame {self.frames[i].frame_id} has no scan")
        return read_scan(p)

    def T_map_body(self, i: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.quaternions[i])
        T[:3, 3] = self.positions[i]
        return T


class SessionWriter:
    """Writes one session. Frame files may be written in any order (and skipped if already present on
    a resumed conversion); :meth:`finalize` writes the calibration, the frames table and, last, the
    ``COMPLETE`` marker.
    """

    def __init__(self, root: str | os.PathLike, name: str, calibration: RigCalibration, image_ext: str = ".png"):
        self.dir = Path(root) / name
        self.name = name
        self.calibration = calibration
        self.image_ext = image_ext
        self.records: list[FrameRecord] = []
        self.dir.mkdir(parents=True, exist_ok=True)
        marker = self.dir / COMPLETE_MARKER
        if marker.exists():  # rewriting a session: it is incomplete until finalized again
            marker.unlink()

    def image_relpath(self, camera: str, frame_id: int) -> str:
        return f"images/{camera}/{frame_id:06d}{self.image_ext}"

    def scan_relpath(self, frame_id: int) -> str:
        return f"scans/{frame_id:06d}.npy"

    def has_frame(self, frame_id: int, with_scan: bool) -> bool:
        """True when every file of this frame is already on disk (resumed conversion)."""
        ok = all((self.dir / self.image_relpath(c, frame_id)).is_file() for c in self.calibration.camera_names)
        return ok and (not with_scan or (self.dir / self.scan_relpath(frame_id)).is_file())

    def add_frame(
        self,
        frame_id: int,
        timestamp_us: int,
        position: Sequence[float],
        quaternion: Sequence[float],
        region: str,
        images: dict[str, np.ndarray] | None = None,
        scan: np.ndarray | None = None,
        has_scan: bool | None = None,
        extras: dict[str, object] | None = None,
    ) -> FrameRecord:
        """Record a frame, writing its images (camera name -> RGB uint8) and scan when given.

        With ``images=None`` the files are expected to exist already (resumed conversion).
        """
        if region not in REGIONS:
            raise PlaceDatasetError(f"frame {frame_id}: region must be one of {REGIONS}, got '{region}'")
        names = self.calibration.camera_names
        if images is not None:
            unknown = set(images) - set(names)
            if unknown:
                raise PlaceDatasetError(f"frame {frame_id}: unknown camera name(s) {sorted(unknown)}; rig has {names}")
            for cam, img in images.items():
                c = self.calibration.camera(cam)
                if img.shape[:2] != (c.height, c.width):
                    raise PlaceDatasetError(
                        f"frame {frame_id} camera '{cam}': image is {img.shape[1]}x{img.shape[0]}, calibration says "
                        f"{c.width}x{c.height}"
                    )
                write_image(self.dir / self.image_relpath(cam, frame_id), img)
        if scan is not None:
            write_scan(self.dir / self.scan_relpath(frame_id), scan)
        with_scan = scan is not None if has_scan is None else has_scan
        rec = FrameRecord(
            frame_id=int(frame_id),
            timestamp_us=int(timestamp_us),
            position=tuple(float(v) for v in position),
            quaternion=tuple(float(v) for v in quaternion),
            region=region,
            images={c: self.image_relpath(c, frame_id) for c in names},
            scan=self.scan_relpath(frame_id) if with_scan else None,
            extras={k: str(v) for k, v in (extras or {}).items()},
        )
        self.records.append(rec)
        return rec

    def finalize(self) -> Path:
        """Write calibration.json and frames.csv, then the COMPLETE marker. Returns the session dir."""
        if not self.records:
            raise PlaceDatasetError(f"{self.dir}: refusing to write an empty session")
        atomic_write_text(self.dir / "calibration.json", json.dumps(self.calibration.to_json(), indent=1))
        atomic_write_text(self.dir / "frames.csv", frames_to_csv(self.records, self.calibration.camera_names))
        atomic_write_text(self.dir / COMPLETE_MARKER, "ok\n")
        return self.dir


def frames_to_csv(records: Iterable[FrameRecord], camera_names: Sequence[str]) -> str:
    records = sorted(records, key=lambda r: r.frame_id)
    extra_keys = sorted({k for r in records for k in r.extras})
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(FRAME_COLUMNS) + [f"image_{c}" for c in camera_names] + ["scan"] + extra_keys)
    for r in records:
        w.writerow(
            [r.frame_id, r.timestamp_us, *(repr(v) for v in r.position), *(repr(v) for v in r.quaternion), r.region]
            + [r.images[c] for c in camera_names]
            + [r.scan or ""]
            + [r.extras.get(k, "") for k in extra_keys]
        )
    return buf.getvalue()


def read_session(session_dir: str | os.PathLike, check_files: bool = True) -> Session:
    """Read and validate one session directory.

    Checks: the COMPLETE marker; calibration (shapes, finite, orthonormal rotations); a non-empty frames
    table whose columns name only known cameras; finite poses with unit quaternions; regions; and, with
    ``check_files``, that every referenced image and scan exists. Image sizes are checked on load.
    """
    d = Path(session_dir)
    if not d.is_dir():
        raise PlaceDatasetError(f"{d}: session directory does not exist")
    if not (d / COMPLETE_MARKER).is_file():
        raise PlaceDatasetError(
            f"{d}: session is incomplete (no {COMPLETE_MARKER} marker; was its writing interrupted?)"
        )
    calib = read_calibration(d / "calibration.json")
    table = d / "frames.csv"
    if not table.is_file():
        raise PlaceDatasetError(f"{table}: frames table is missing")
    with open(table, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        rows = list(reader)
    if header is None:
        raise PlaceDatasetError(f"{table}: empty file (no header)")
    missing = [c for c in FRAME_COLUMNS if c not in header]
    if missing:
        raise PlaceDatasetError(f"{table}: missing column(s) {missing}")
    image_cols = [h for h in header if h.startswith("image_")]
    table_cams = [h[len("image_") :] for h in image_cols]
    for cam in table_cams:
        if cam not in calib.camera_names:
            raise PlaceDatasetError(
                f"{table}: column 'image_{cam}' names unknown camera '{cam}'; calibration.json has {calib.camera_names}"
            )
    for cam in calib.camera_names:
        if cam not in table_cams:
            raise PlaceDatasetError(f"{table}: no column 'image_{cam}' for calibrated camera '{cam}'")
    if not rows:
        raise PlaceDatasetError(f"{table}: session is empty (no frames)")
    col = {h: i for i, h in enumerate(header)}
    known = set(FRAME_COLUMNS) | set(image_cols) | {"scan"}
    extra_cols = [h for h in header if h not in known]
    frames = []
    pose = np.empty((len(rows), 7))
    for n, row in enumerate(rows):
        line = n + 2
        if len(row) != len(header):
            raise PlaceDatasetError(f"{table}: line {line} has {len(row)} fields, header has {len(header)}")
        try:
            fid = int(row[col["frame_id"]])
            ts = int(row[col["timestamp_us"]])
            vals = [float(row[col[k]]) for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        except ValueError as e:
            raise PlaceDatasetError(f"{table}: line {line}: {e}") from e
        if not np.all(np.isfinite(vals)):
            bad = [k for k, v in zip(("x", "y", "z", "qw", "qx", "qy", "qz"), vals) if not np.isfinite(v)]
            raise PlaceDatasetError(f"{table}: line {line} (frame {fid}): non-finite pose field(s) {bad}")
        qn = float(np.linalg.norm(vals[3:]))
        if abs(qn - 1.0) > QUAT_NORM_TOL:
            raise PlaceDatasetError(
                f"{table}: line {line} (frame {fid}): pose quaternion has norm {qn:.6f}; the rotation is not "
                "orthonormal (a unit quaternion qw, qx, qy, qz is required)"
            )
        region = row[col["region"]]
        if region not in REGIONS:
            raise PlaceDatasetError(f"{table}: line {line} (frame {fid}): region '{region}' not in {REGIONS}")
        pose[n] = vals
        scan = row[col["scan"]] if "scan" in col else ""
        frames.append(
            FrameRecord(
                frame_id=fid,
                timestamp_us=ts,
                position=tuple(vals[:3]),
                quaternion=tuple(vals[3:]),
                region=region,
                images={cam: row[col["image_" + cam]] for cam in calib.camera_names},
                scan=scan or None,
                extras={k: row[col[k]] for k in extra_cols},
            )
        )
    if check_files:
        for fr in frames:
            for cam, rel in fr.images.items():
                if not (d / rel).is_file():
                    raise PlaceDatasetError(f"{d / rel}: image file is missing (frame {fr.frame_id}, camera '{cam}')")
            if fr.scan is not None and not (d / fr.scan).is_file():
                raise PlaceDatasetError(f"{d / fr.scan}: scan file is missing (frame {fr.frame_id})")
    quats = pose[:, 3:] / np.linalg.norm(pose[:, 3:], axis=1, keepdims=True)
    return Session(
        name=d.name,
        root=d,
        calibration=calib,
        frames=frames,
        positions=pose[:, :3].copy(),
        quaternions=quats,
        yaw=yaw_of_quat(quats),
        regions=np.array([f.region for f in frames]),
        timestamps_us=np.array([f.timestamp_us for f in frames], dtype=np.int64),
    )


# --------------------------------------------------------------------------------------------- dataset
def write_dataset_manifest(root: str | os.PathLike, name: str, sessions: Sequence[str], **meta) -> Path:
    """Atomically write ``dataset.json`` naming the sessions and any metadata (regions, source config)."""
    path = Path(root) / "dataset.json"
    atomic_write_text(
        path, json.dumps({"name": name, "format_version": FORMAT_VERSION, "sessions": list(sessions), **meta}, indent=1)
    )
    return path


def read_dataset_manifest(root: str | os.PathLike) -> dict:
    path = Path(root) / "dataset.json"
    data = read_json(path, f"dataset manifest is missing (is '{root}' a prepared place dataset?)")
    for key in ("name", "sessions"):
        if key not in data:
            raise PlaceDatasetError(f"{path}: missing field '{key}'")
    return data


def read_dataset(
    root: str | os.PathLike, sessions: Sequence[str] | None = None, check_files: bool = True
) -> dict[str, Session]:
    """Read the named sessions (default: all in the manifest) -> {name: Session}."""
    manifest = read_dataset_manifest(root)
    names = list(sessions) if sessions is not None else list(manifest["sessions"])
    for n in names:
        if n not in manifest["sessions"]:
            raise PlaceDatasetError(f"{Path(root) / 'dataset.json'}: unknown session '{n}'; has {manifest['sessions']}")
    return {n: read_session(Path(root) / n, check_files=check_files) for n in names}
