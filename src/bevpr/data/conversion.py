"""The raw-dataset conversion template: one :func:`run_conversion` for NCLT, Oxford and your own rig.

A converter (:mod:`bevpr.data.nclt`, :mod:`bevpr.data.oxford`, :mod:`bevpr.data.own_rig`) supplies only
what is specific to its dataset, as a :class:`Converter`:

- the rig calibration of the converted images (:class:`~bevpr.data.format.RigCalibration`);
- ``candidates(session, report)``: the session's convertible frames (timestamps, map poses, the
  planar positions the regions are configured in, one picklable job per frame), skips counted in the
  report;
- ``frame_job(job)``: a module-level function converting one frame in a worker, usually
  ``run_frame(job, load)`` (:mod:`bevpr.data.frame_jobs`) with a dataset ``load(job) -> (images, points)``.

:func:`run_conversion` owns the rest: the session loop, distance subsampling and ``max_frames``,
regions (automatic validation centre included), resumable per-session writing
(:func:`bevpr.data.frame_jobs.convert_session`), the dataset manifest and the conversion report.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from bevpr.data.format import PlaceDatasetError, RigCalibration, write_dataset_manifest
from bevpr.data.frame_jobs import convert_session
from bevpr.data.raw_utils import (
    ConversionReport,
    RawDataError,
    RegionSpec,
    assign_regions,
    auto_val_center,
    subsample_by_distance,
)

log = logging.getLogger(__name__)


@dataclass
class Candidates:
    """A session's convertible frames, in time order, before subsampling (N of them).

    Attributes:
        timestamp_us: (N,) int64 microseconds.
        position: (N, 3) T_map_body translation, metres (map frame, z up).
        quaternion: (N, 4) T_map_body rotation (w, x, y, z).
        job: ``i -> dict``, the picklable job of candidate i for the converter's ``frame_job`` (source
            files, per-frame transforms); called for the kept frames only.
        native_xy: (N, 2) planar positions in the frame the regions are configured in (metres);
            None: the map x, y.
        regions: N region names given by the data itself (used when no region discs are configured).
        with_scan: whether the frames have a LiDAR scan.
    """

    timestamp_us: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    job: Callable[[int], dict]
    native_xy: np.ndarray | None = None
    regions: Sequence[str] | None = None
    with_scan: bool = True

    def planar(self) -> np.ndarray:
        return self.position[:, :2] if self.native_xy is None else self.native_xy


@dataclass
class Converter:
    """What one dataset contributes to :func:`run_conversion`.

    Attributes:
        source: the dataset's name in messages and the manifest ("NCLT", "Oxford Radar RobotCar", ...).
        raw: the raw root (named in errors).
        calibration: the rig calibration of the converted images.
        candidates: ``(session, report) -> Candidates``.
        frame_job: ``job -> result`` (module level: it runs in worker processes).
        params: everything that determines the frame files (resume key), besides the session name.
        initializer / initargs: per-process set-up of ``frame_job`` (e.g. undistortion maps).
        region_frame: how the configured regions' coordinates are defined (manifest), e.g.
            "NCLT local NED metres (x north, y east)".
        manifest: further manifest entries (map frame, origin, extra extrinsics).
    """

    source: str
    raw: Path
    calibration: RigCalibration
    candidates: Callable[[str, ConversionReport], Candidates]
    frame_job: Callable[[dict], dict]
    params: dict
    initializer: Callable | None = None
    initargs: tuple = ()
    region_frame: str = "map x, y metres"
    manifest: dict = field(default_factory=dict)


@dataclass
class ConversionOptions:
    """How to run a conversion (from ``data.convert`` and the ``options`` of ``bevpr-prepare``)."""

    subsample_distance: float = 0.0
    max_frames: int | None = None
    image_ext: str = ".jpg"
    workers: int = 1
    overwrite: bool = False
    strict: bool = False
    preview: bool = False


def run_conversion(
    converter: Converter,
    root: str | Path,
    name: str,
    sessions: Sequence[str],
    regions: dict | RegionSpec | None,
    options: ConversionOptions,
) -> Path:
    """Convert ``sessions`` into a place dataset at ``root``; returns ``root``.

    Per session: the converter's candidates, subsampled to one frame per ``subsample_distance`` metres
    (then the first ``max_frames``), regions from the configured discs (``regions``: test / val with
    centre, radius, buffer in the converter's ``region_frame``; val centre "auto" is chosen on the
    first session's trajectory), else from the data's own region column, else all "train"; then the
    resumable writer. Finally the manifest (``dataset.json``) and ``conversion_report.json``.
    Raises :class:`RawDataError` naming the session when one has no convertible frame.
    """
    root = Path(root).expanduser()
    root.mkdir(parents=True, exist_ok=True)
    sessions = [str(s) for s in sessions]
    if not sessions:
        raise RawDataError(f"{converter.raw}: no session to convert")
    report = ConversionReport()
    cand = {s: converter.candidates(s, report) for s in sessions}  # poses first: the val centre depends on them
    kept = {s: _subsample(cand[s], options, converter.raw, s) for s in sessions}
    spec = regions if isinstance(regions, RegionSpec) or regions is None else RegionSpec.from_cfg(regions)
    if spec is not None and spec.val_center is None:
        spec.val_center = auto_val_center(cand[sessions[0]].planar()[kept[sessions[0]]], spec)
        report.notes.append(
            f"validation centre chosen automatically at {spec.val_center} ({converter.region_frame}; see raw_utils)"
        )
    params = {**converter.params, "regions": None if spec is None else spec.__dict__}
    for s in sessions:
        c, idx = cand[s], kept[s]
        frames = [
            {
                "timestamp_us": int(c.timestamp_us[i]),
                "position": c.position[i],
                "quaternion": c.quaternion[i],
                "region": str(r),
                "job": c.job(int(i)),
            }
            for i, r in zip(idx, _regions(c, idx, spec, s, report))
        ]
        convert_session(
            root, s, converter.calibration, frames, converter.frame_job, params, report,
            image_ext=options.image_ext, workers=options.workers, overwrite=options.overwrite,
            strict=options.strict, initializer=converter.initializer, initargs=converter.initargs,
            with_scan=c.with_scan,
        )  # fmt: skip
    meta = dict(converter.manifest)
    if spec is not None:
        meta["regions"] = {
            "frame": converter.region_frame,
            "test": {"center": list(spec.test_center), "radius": spec.test_radius, "buffer": spec.test_buffer},
            "val": {"center": list(spec.val_center), "radius": spec.val_radius, "buffer": spec.val_buffer},
        }
    write_dataset_manifest(root, name, sessions, source=converter.source, conversion=report.to_json(), **meta)
    report.write(root)
    log.info("%s conversion finished at %s\n%s", converter.source, root, report.summary())
    print(f"{converter.source} conversion report ({root}):\n{report.summary()}")
    if options.preview:  # LiDAR-on-image overlays of one frame per session
        from bevpr.data.calibration_check import check_dataset

        check_dataset(root, root / "preview", frames=1)
    return root


def _subsample(c: Candidates, options: ConversionOptions, raw: Path, session: str) -> np.ndarray:
    idx = subsample_by_distance(c.position[:, :2], float(options.subsample_distance))
    if options.max_frames:
        idx = idx[: int(options.max_frames)]
    if len(idx) == 0:
        raise RawDataError(f"{raw}: session {session} has no convertible frame (see the skip report)")
    return idx


def _regions(c: Candidates, idx: np.ndarray, spec: RegionSpec | None, session: str, report: ConversionReport):
    if spec is not None:
        return assign_regions(c.planar()[idx], spec)
    if c.regions is not None:
        return [c.regions[i] for i in idx]
    report.notes.append(f"{session}: no regions given, every frame is 'train'")
    return ["train"] * len(idx)


def options_from_config(conv: dict, opts: dict) -> ConversionOptions:
    """:class:`ConversionOptions` from ``data.convert`` and the ``options`` node of ``bevpr-prepare``
    (``options.strict`` overrides ``data.convert.strict``)."""
    strict = conv.get("strict", False) if opts.get("strict") is None else opts["strict"]
    return ConversionOptions(
        subsample_distance=float(conv.get("subsample_distance") or 0.0),
        max_frames=None if not conv.get("max_frames") else int(conv["max_frames"]),
        image_ext=str(conv.get("image_ext", ".jpg")),
        workers=int(opts.get("workers", 1) or 1),
        overwrite=bool(opts.get("overwrite", False)),
        strict=bool(strict),
        preview=bool(opts.get("preview", False)),
    )


def raw_root(cfg: dict, example: str) -> Path:
    """``data.raw_root`` as an existing folder, else a clear error naming the key."""
    if not cfg.get("raw_root"):
        raise PlaceDatasetError(
            f"data.raw_root is not set: pass data.raw_root=/path/to/{example} (see docs/datasets.md)"
        )
    raw = Path(cfg["raw_root"]).expanduser()
    if not raw.is_dir():
        raise RawDataError(f"{raw}: data.raw_root does not exist")
    return raw


def as_dict(cfg) -> dict:
    """A (resolved) plain dict of a config node, dict or None."""
    if cfg is None:
        return {}
    return OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
