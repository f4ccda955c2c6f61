"""Resumable writing of one converted session, frame by frame (used by :func:`bevpr.data.conversion.run_conversion`).

- :func:`run_frame`: the worker skeleton of every converter (load one frame, write its files atomically,
  report the outcome);
- :func:`run_frame_jobs`: the frame jobs, serially or in a process pool;
- resume bookkeeping: a session folder records the hash of the parameters it was written with, so an
  interrupted conversion keeps the frames already written;
- :func:`convert_session`: all of it around :class:`bevpr.data.format.SessionWriter`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bevpr.data.files import atomic_write_text, write_image, write_scan
from bevpr.data.raw_utils import CalibrationMismatchError, ConversionReport, RawDataError


def read_raw_image(path: str, flags: int) -> np.ndarray:
    """``cv2.imread`` that raises :class:`RawDataError` naming the file when it cannot be decoded."""
    import cv2

    img = cv2.imread(path, flags)
    if img is None:
        raise RawDataError(f"{path}: cannot read or decode image")
    return img


def run_frame(job: dict, load: Callable[[dict], tuple[dict, np.ndarray | None]]) -> dict:
    """The worker skeleton of every converter: load one frame, write its files, report the outcome.

    ``load(job) -> (images {camera: (H, W, 3) uint8 RGB}, points (N, 4) float32 body frame or None)``
    reads and converts the raw files. A :class:`RawDataError` there skips the frame (returned as
    ``{"frame_id", "ok": False, "reason", "detail"}``, counted by the caller); a
    :class:`CalibrationMismatchError` (the data contradicts its calibration) stops the conversion.
    Files are written only after the whole frame loaded, each atomically.
    """
    fid = job["frame_id"]
    try:
        images, points = load(job)
    except CalibrationMismatchError:
        raise
    except RawDataError as e:
        return {"frame_id": fid, "ok": False, "reason": "unreadable input", "detail": str(e)}
    for cam, img in images.items():
        write_image(job["out_images"][cam], img)
    if job.get("out_scan") is not None:
        write_scan(job["out_scan"], points)
    return {"frame_id": fid, "ok": True}


# --------------------------------------------------------------------------------------------- resume
RESUME_FILE = ".conversion_key"


def conversion_key(params: dict) -> str:
    """A short hash of the parameters that determine a session's frame files."""
    return hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]


def prepare_resume(session_dir: Path, key: str, overwrite: bool) -> bool:
    """Whether frame files already present in ``session_dir`` may be reused (resumed conversion).

    They may when the directory was written with the same conversion parameters (``key``) and
    ``overwrite`` is false. The key is (re)written either way, before any frame.
    """
    session_dir.mkdir(parents=True, exist_ok=True)
    p = session_dir / RESUME_FILE
    reuse = (not overwrite) and p.is_file() and p.read_text().strip() == key
    atomic_write_text(p, key + "\n")
    return reuse


def session_complete(session_dir: Path, key: str) -> bool:
    p = session_dir / RESUME_FILE
    return (session_dir / "COMPLETE").is_file() and p.is_file() and p.read_text().strip() == key


def run_frame_jobs(fn, jobs: list, workers: int = 1, initializer=None, initargs=()):
    """Apply ``fn(job) -> result`` to each job, serially or in a process pool; yields results in order.

    ``initializer(*initargs)`` runs once per process (also in the serial case) to load shared state
    such as undistortion maps. Exceptions propagate (a worker's :class:`CalibrationMismatchError`
    stops the conversion); per-frame problems are reported by ``fn`` in its result instead.
    """
    if workers <= 1 or len(jobs) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for j in jobs:
            yield fn(j)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=int(workers), mp_context=ctx, initializer=initializer, initargs=initargs
    ) as ex:
        yield from ex.map(fn, jobs, chunksize=max(1, min(16, len(jobs) // (4 * int(workers)) or 1)))


def convert_session(
    root: Path,
    name: str,
    calib,
    frames: list[dict],
    job_fn,
    params: dict,
    report: ConversionReport,
    *,
    image_ext: str = ".jpg",
    workers: int = 1,
    overwrite: bool = False,
    strict: bool = False,
    initializer=None,
    initargs=(),
    with_scan: bool = True,
) -> Path:
    """Write one session of a raw conversion: resumable, atomic per frame, skips counted.

    ``frames`` are in final order (frame_id = position), each with ``timestamp_us``, ``position``
    (3,), ``quaternion`` (4,), ``region`` and ``job`` (a picklable dict for ``job_fn``; the runner
    adds ``frame_id``, ``out_images`` {camera: path} and ``out_scan``). ``job_fn(job)`` writes the
    frame's files and returns {"frame_id", "ok"[, "reason", "detail"]}. A session already complete
    with the same ``params`` is kept; otherwise frames whose files exist (same params) are reused.
    """
    from bevpr.data.format import SessionWriter

    sdir = Path(root) / name
    key = conversion_key({**params, "session": name})
    if not overwrite and session_complete(sdir, key):
        report.notes.append(f"{name}: already complete, kept as is")
        for f in frames:
            report.count(name, f["region"])
        return sdir
    reuse = prepare_resume(sdir, key, overwrite)
    writer = SessionWriter(root, name, calib, image_ext=image_ext)
    jobs = []
    for fid, f in enumerate(frames):
        if reuse and writer.has_frame(fid, with_scan=with_scan):
            continue
        job = dict(f["job"])
        job["frame_id"] = fid
        job["out_images"] = {c: str(writer.dir / writer.image_relpath(c, fid)) for c in calib.camera_names}
        job["out_scan"] = str(writer.dir / writer.scan_relpath(fid)) if with_scan else None
        jobs.append(job)
    results = {}
    for res in run_frame_jobs(job_fn, jobs, workers, initializer, initargs):
        results[res["frame_id"]] = res
        if not res["ok"] and strict:
            raise RawDataError(res["detail"])
    for fid, f in enumerate(frames):
        res = results.get(fid)
        if res is not None and not res["ok"]:
            report.skip(name, res["reason"], res["detail"])
            continue
        report.count(name, "written" if res is not None else "resumed")
        report.count(name, f["region"])
        writer.add_frame(
            fid,
            int(f["timestamp_us"]),
            f["position"],
            f["quaternion"],
            str(f["region"]),
            images=None,
            has_scan=with_scan,
        )
    if not writer.records:
        raise RawDataError(f"{sdir}: no frame of session {name} could be converted (see the skip report)")
    present = {r.region for r in writer.records}
    for region in ("train", "val", "test"):
        if region not in present:
            report.notes.append(f"WARNING: session {name} has no '{region}' frames (check the region settings)")
    return writer.finalize()
