"""Cached synthetic datasets: render missing (session, region) units on first use, atomically, and
assemble a dataset root (a *view*) over exactly the requested sessions and regions.

Layout and keys: :mod:`bevpr.data.synthetic.cache`. A unit is rendered into
``<unit>.tmp-<pid>`` and renamed into place when complete, under an exclusive file lock per unit,
so an interrupted run never leaves a unit that reads as complete and two processes that race for
the same unit render it once. A view is a small directory (``dataset.json``; per session a frames
table and calibration, and relative links to the units) written the same way.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import platform
import shutil
import uuid
from collections.abc import Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np

from bevpr.data.format import (
    FrameRecord,
    PlaceDatasetError,
    atomic_write_text,
    frames_to_csv,
    read_dataset_manifest,
    read_session,
    write_dataset_manifest,
)
from bevpr.data.synthetic import workers as gen
from bevpr.data.synthetic.cache import (
    dataset_key,
    plain,
    requested_units,
    session_key,
    synthetic_config,
    unit_dir,
    view_key,
    world_dir,
)
from bevpr.data.synthetic.world import build_town

log = logging.getLogger(__name__)
COMPLETE = "COMPLETE"


def is_complete(root: Path) -> bool:
    """True when ``root`` holds a manifest marked complete and every session, and every unit it links
    to, has its COMPLETE marker."""
    try:
        manifest = read_dataset_manifest(root)
    except PlaceDatasetError:
        return False
    units = manifest.get("frames") or {}
    return bool(manifest.get("complete")) and all(
        (root / s / COMPLETE).is_file() and all((root / s / r / COMPLETE).is_file() for r in units.get(s, ()))
        for s in manifest["sessions"]
    )


@contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _tmp(path: Path) -> Path:
    return path.parent / f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _commit(tmp: Path, final: Path) -> None:
    """Rename a finished directory into place (replacing an old one)."""
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)


def render_missing(data_cfg: Mapping, cfg: dict, units: dict[str, list[str]], workers: int, overwrite: bool) -> dict:
    """Render the (session, region) units of ``units`` that are not on disk (all with ``overwrite``)."""
    world = world_dir(data_cfg, cfg)
    wanted = sorted((n, r) for n, rs in units.items() for r in rs)
    with ExitStack() as stack:
        for n, r in wanted:  # sorted order: no deadlock between processes
            stack.enter_context(_locked(world / "locks" / f"{n}-{session_key(cfg, n)}.{r}.lock"))
        todo = {(n, r): unit_dir(world, cfg, n, r) for n, r in wanted}
        todo = {u: d for u, d in todo.items() if overwrite or not (d / COMPLETE).is_file()}
        if not todo:
            return {}
        log.info(
            "rendering synthetic world %s (%s, rig %s, seed %d): %s with %d worker(s)",
            dataset_key(cfg), cfg["world"]["size"], cfg["rig"], cfg["seed"],
            ", ".join(f"{n}/{r}" for n, r in todo), workers,
        )  # fmt: skip
        tmps = {u: _tmp(d) for u, d in todo.items()}
        for d in todo.values():  # we hold the unit's lock: any temp dir of it is a dead run's
            for stale in d.parent.glob(f".{d.name}.tmp-*"):
                shutil.rmtree(stale, ignore_errors=True)
            d.parent.mkdir(parents=True, exist_ok=True)

        def commit(n: str, r: str, ctx) -> None:  # as soon as a unit is complete
            t = tmps[(n, r)]
            atomic_write_text(t / "render.json", json.dumps(_unit_meta(cfg, ctx, r), indent=1))
            _commit(t, todo[(n, r)])

        try:
            stats = gen.render_units(cfg, tmps, workers=workers, on_done=commit)
        except BaseException:
            for t in tmps.values():
                shutil.rmtree(t, ignore_errors=True)
            raise
    log.info("synthetic world %s: %s", world, stats)
    return stats


def _unit_meta(cfg: dict, ctx, region: str) -> dict:
    return {
        "session": ctx.name,
        "session_key": session_key(cfg, ctx.name),
        "region": region,
        "spec": ctx.spec,
        "frames": int(len(ctx.frames_in(region))),
        "render_extrinsics": ctx.T_body_cam_render.tolist(),
        "camera_time_offsets_s": ctx.time_offsets.tolist(),
        "machine": {"numpy": np.__version__, "python": platform.python_version(), "cpu": platform.processor()},
    }


def _write_view(data_cfg: Mapping, cfg: dict, units: dict[str, list[str]], view: Path) -> None:
    world = world_dir(data_cfg, cfg)
    tmp = _tmp(view)
    tmp.mkdir(parents=True)
    meta_units = {}
    try:
        for n, regions in units.items():
            sdir = tmp / n
            sdir.mkdir()
            records: list[FrameRecord] = []
            calib = None
            for r in regions:
                unit = unit_dir(world, cfg, n, r)
                os.symlink(os.path.relpath(unit, sdir), sdir / r)
                s = read_session(unit, check_files=False)
                calib = s.calibration
                for f in s.frames:  # paths through the link to the unit
                    images = {c: f"{r}/{p}" for c, p in f.images.items()}
                    records.append(replace(f, images=images, scan=None if f.scan is None else f"{r}/{f.scan}"))
                meta_units[f"{n}/{r}"] = json.loads((unit / "render.json").read_text())
            shutil.copyfile(unit_dir(world, cfg, n, regions[0]) / "calibration.json", sdir / "calibration.json")
            atomic_write_text(sdir / "frames.csv", frames_to_csv(records, calib.camera_names))
            atomic_write_text(sdir / COMPLETE, "ok\n")
        town = build_town(cfg["world"], cfg["seed"])
        write_dataset_manifest(
            tmp,
            "synthetic",
            list(units),
            key=dataset_key(cfg),
            session_keys={n: session_key(cfg, n) for n in units},
            config={**cfg, "world": {**cfg["world"], "sessions": {n: cfg["world"]["sessions"][n] for n in units}}},
            regions={r: {"x": list(town.regions[r]), "route_s": list(town.region_s[r])} for r in town.regions},
            route_length_m=round(float(town.route_s[-1]), 1),
            frames={n: {r: meta_units[f"{n}/{r}"]["frames"] for r in rs} for n, rs in units.items()},
            render_extrinsics={n: meta_units[f"{n}/{rs[0]}"]["render_extrinsics"] for n, rs in units.items()},
            camera_time_offsets_s={n: meta_units[f"{n}/{rs[0]}"]["camera_time_offsets_s"] for n, rs in units.items()},
            machine={u: m["machine"] for u, m in meta_units.items()},
            complete=True,
        )
        with _locked(world / "locks" / f"view-{view.name}.lock"):
            if is_complete(view):
                shutil.rmtree(tmp)
            else:
                _commit(tmp, view)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def prepare_synthetic(data_cfg: Mapping, options: Mapping | None = None) -> Path:
    """Generate (or reuse) the synthetic sessions and regions a data config needs; returns the
    dataset root (readable by :func:`bevpr.data.format.read_dataset`).

    ``options``: ``sessions`` / ``regions`` (default: what the data config uses, see
    :func:`~bevpr.data.synthetic.cache.requested_units`), ``overwrite`` (re-render them),
    ``workers`` (processes, default 2), ``preview`` (write ``preview.png``, a contact sheet of one frame).
    """
    options = plain(options or {})
    cfg = synthetic_config(data_cfg)
    units = requested_units(data_cfg, cfg, options.get("sessions"), options.get("regions"))
    view = world_dir(data_cfg, cfg) / "views" / view_key(cfg, units)
    overwrite = bool(options.get("overwrite", False))
    if overwrite or not is_complete(view):
        workers = int(options.get("workers", 2) or 1)
        render_missing(data_cfg, cfg, units, workers, overwrite)
        _write_view(data_cfg, cfg, units, view)
    if options.get("preview", False):
        from bevpr.data.synthetic.preview import write_contact_sheet

        path = write_contact_sheet(view, float(plain(data_cfg).get("bev_range", 32.0)))
        log.info("preview written to %s", path)
    return view


def ensure_synthetic(
    data_cfg: Mapping,
    sessions: Sequence[str] | None = None,
    regions: Sequence[str] | None = None,
    *,
    workers: int | None = None,
) -> Path:
    """Dataset root holding ``sessions`` (None: the training, val and test sessions of ``data_cfg``)
    over ``regions`` (None: per session, the regions the config uses it in; ``test`` for a session it
    does not use), rendering what is missing first. An unknown session name is a ``ValueError`` that
    names ``data.world.sessions`` / ``data.test.queries`` and lists the known sessions."""
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    opts = {"workers": workers, "sessions": None if sessions is None else list(sessions)}
    opts["regions"] = None if regions is None else list(regions)
    return prepare_synthetic(data_cfg, opts)
