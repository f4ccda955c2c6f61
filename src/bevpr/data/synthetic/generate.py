"""Generate the synthetic place dataset: cache key, atomic generation, worker processes, preview.

``prepare_synthetic(data_cfg, options)`` renders every session of the world described by
``data_cfg`` (``world``, ``rig``, ``image_size``, ``seed``) into
``data_cfg.root/<key>``, where ``<key>`` is a short hash of exactly those settings; a complete
cached dataset is reused. Generation happens in ``<root>/.<key>.tmp-<pid>`` and is renamed into
place at the end, so an interrupted run never leaves a dataset that reads as complete.
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevpr.data.format import (
    PlaceDatasetError,
    RigCalibration,
    SessionWriter,
    read_dataset_manifest,
    write_dataset_manifest,
    write_image,
    write_scan,
)
from bevpr.data.synthetic.render import Appearance, Textures, render_camera, render_lidar, shadow_raster
from bevpr.data.synthetic.rigs import build_rig
from bevpr.data.synthetic.scene import Scene
from bevpr.data.synthetic.sessions import (
    Movers,
    Trajectory,
    camera_time_offsets,
    make_appearance,
    merge_scenes,
    name_seed,
    perturbed_extrinsics,
    plan_trajectory,
    session_specs,
    session_static_scene,
)
from bevpr.data.synthetic.world import Town, build_town, resolve_world_params
from bevpr.geometry.transforms import make_se3, matrix_to_quat, rot_z, transform_points

log = logging.getLogger(__name__)

GENERATOR_VERSION = 1
DEFAULT_LIDAR = {
    "beams": 32,
    "vfov_deg": [-25.0, 15.0],
    "azimuth_resolution_deg": 1.0,
    "max_range": 60.0,
    "min_range": 1.0,
    "range_noise": 0.02,
    "height": 1.9,
}


def _plain(x):
    """OmegaConf / mapping -> plain python containers."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, DictConfig | ListConfig):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


def synthetic_config(data_cfg: Mapping) -> dict:
    """The settings that define the generated dataset (and its cache key) from a data config."""
    d = _plain(data_cfg)
    for key in ("root", "seed", "rig", "image_size"):
        if key not in d:
            raise ValueError(f"config key 'data.{key}' is missing for data=synthetic")
    world = resolve_world_params(d.get("world") or {})
    world["lidar"] = {**DEFAULT_LIDAR, **{k: v for k, v in (world.get("lidar") or {}).items() if v is not None}}
    world["sessions"] = session_specs(world)
    world.pop("extra_queries", None)
    return {
        "world": world,
        "rig": d["rig"],
        "image_size": [int(v) for v in d["image_size"]],
        "seed": int(d["seed"]),
        "version": GENERATOR_VERSION,
    }


def dataset_key(cfg: dict) -> str:
    """Short hash (10 hex digits) of a :func:`synthetic_config` dict."""
    return hashlib.sha1(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:10]


def dataset_dir(data_cfg: Mapping) -> Path:
    """Cache directory ``data.root/<key>`` of this configuration."""
    cfg = synthetic_config(data_cfg)
    return Path(str(_plain(data_cfg)["root"])) / dataset_key(cfg)


def is_complete(root: Path) -> bool:
    """True when ``root`` holds a manifest marked complete and every session has its COMPLETE marker."""
    try:
        manifest = read_dataset_manifest(root)
    except PlaceDatasetError:
        return False
    return bool(manifest.get("complete")) and all((root / s / "COMPLETE").is_file() for s in manifest["sessions"])


# --------------------------------------------------------------------------------------------- world state
@dataclass
class SessionContext:
    name: str
    spec: dict
    traj: Trajectory
    static: Scene
    movers: Movers
    appearance: Appearance
    T_body_cam_render: np.ndarray  # (V, 4, 4) perturbed extrinsics used for rendering
    time_offsets: np.ndarray  # (V,) seconds
    textures: Textures  # world textures + this session's ground shadows


@dataclass
class WorldState:
    cfg: dict
    town: Town
    textures: Textures
    rig: RigCalibration
    sessions: dict[str, SessionContext]


def build_state(cfg: dict) -> WorldState:
    """Build the town, the rig and every session's plan and objects from a :func:`synthetic_config`."""
    seed = cfg["seed"]
    world = cfg["world"]
    town = build_town(world, seed)
    rig = build_rig(cfg["rig"], cfg["image_size"], world["lidar"])
    sessions = {}
    for name, spec in world["sessions"].items():
        rng = np.random.default_rng([seed, name_seed(name), 1])
        traj = plan_trajectory(town, spec, world, rng)
        static = session_static_scene(town, spec, seed, rng)
        movers = Movers.sample(town, spec, rng)
        app = make_appearance(spec, rng)
        frng = np.random.default_rng([seed, name_seed(name), 2])
        T_render = perturbed_extrinsics(rig.extrinsics().astype(np.float64), spec["faults"], frng)
        tex = Textures(town.atlas, town.ground, shadow_raster(static, app.sun_dir, town.ground))
        offsets = camera_time_offsets(len(rig.cameras), spec["faults"])
        sessions[name] = SessionContext(name, spec, traj, static, movers, app, T_render, offsets, tex)
    return WorldState(cfg, town, Textures(town.atlas, town.ground), rig, sessions)


def body_pose(xy: np.ndarray, yaw: float) -> np.ndarray:
    """``T_map_body`` (4, 4) of a body on the ground (z = 0, level) at ``xy`` with heading ``yaw``."""
    return make_se3(rot_z(yaw), [float(xy[0]), float(xy[1]), 0.0])


def render_frame(state: WorldState, session: str, i: int) -> tuple[dict[str, np.ndarray], np.ndarray, dict]:
    """Render frame ``i`` of ``session`` -> (camera name -> RGB uint8, scan (N, 4) body frame, record)."""
    ctx = state.sessions[session]
    tr = ctx.traj
    seed = state.cfg["seed"]
    rng = np.random.default_rng([seed, name_seed(session), 3, i])
    t = float(tr.time[i])
    T_map_body = body_pose(tr.xy[i], tr.yaw[i])
    vis = float(state.cfg["world"].get("view_distance", 90.0))
    scene = merge_scenes(ctx.static.near(tr.xy[i], vis + 12.0), ctx.movers.scene_at(t, tr.xy[i]))
    H, W = state.cfg["image_size"]
    images = {}
    gain = float(rng.uniform(0.94, 1.06))
    for k, cam in enumerate(state.rig.cameras):
        dt = float(ctx.time_offsets[k])
        if dt != 0.0:
            xy_k, yaw_k = tr.pose_at(i, dt)
            T_mb = body_pose(xy_k, yaw_k)
        else:
            T_mb = T_map_body
        images[cam.name] = render_camera(
            scene,
            ctx.textures,
            ctx.appearance,
            cam.K,
            T_mb @ ctx.T_body_cam_render[k],
            (H, W),
            rng,
            max_distance=vis,
            gain=gain,
        )[0]
    T_bl = state.rig.T_body_lidar
    pts = render_lidar(scene, ctx.textures, ctx.appearance, T_map_body @ T_bl, state.cfg["world"]["lidar"], rng)
    scan = np.concatenate([transform_points(T_bl, pts[:, :3].astype(np.float64)), pts[:, 3:]], axis=1).astype(
        np.float32
    )
    region = str(state.town.region_of(tr.xy[i : i + 1])[0])
    rec = {
        "frame_id": i,
        "timestamp_us": int(round(t * 1e6)),
        "position": [float(tr.xy[i, 0]), float(tr.xy[i, 1]), 0.0],
        "quaternion": matrix_to_quat(T_map_body[:3, :3]).tolist(),
        "region": region,
        "extras": {
            "reversed": int(tr.direction[i] < 0),
            "chunk": int(tr.chunk[i]),
            "route_s": f"{tr.s[i]:.2f}",
            "speed": f"{tr.speed[i]:.2f}",
        },
    }
    return images, scan, rec


_STATE: WorldState | None = None
_OUT: Path | None = None


def _init_worker(cfg: dict, out: str) -> None:
    global _STATE, _OUT
    if _STATE is None or _STATE.cfg != cfg:
        _STATE = build_state(cfg)
    _OUT = Path(out)


def _work(task: tuple[str, list[int]]) -> list[dict]:
    session, frames = task
    assert _STATE is not None and _OUT is not None
    cams = [c.name for c in _STATE.rig.cameras]
    recs = []
    for i in frames:
        images, scan, rec = render_frame(_STATE, session, i)
        sdir = _OUT / session
        for c in cams:
            write_image(sdir / f"images/{c}/{i:06d}.png", images[c])
        write_scan(sdir / f"scans/{i:06d}.npy", scan)
        recs.append(rec)
    return recs


def _progress(total: int, desc: str):
    import sys

    from tqdm.auto import tqdm

    interactive = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, mininterval=0.5 if interactive else 15.0)


def generate(cfg: dict, out: Path, workers: int = 1, chunk: int = 8) -> dict:
    """Render every session of ``cfg`` into ``out`` (a fresh directory). Returns timing statistics."""
    global _STATE, _OUT
    t0 = time.perf_counter()
    state = build_state(cfg)
    t_build = time.perf_counter() - t0
    writers = {n: SessionWriter(out, n, state.rig) for n in state.sessions}
    tasks = []
    for n, ctx in state.sessions.items():
        idx = list(range(len(ctx.traj.s)))
        tasks += [(n, idx[a : a + chunk]) for a in range(0, len(idx), chunk)]
    total = sum(len(t[1]) for t in tasks)
    bar = _progress(total, "synthetic")
    t1 = time.perf_counter()
    if workers <= 1:
        _STATE, _OUT = state, out
        results = map(_work, tasks)
        pool = None
    else:
        _STATE, _OUT = state, out  # inherited by forked workers; spawned ones rebuild it
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        pool = mp.get_context(method).Pool(workers, initializer=_init_worker, initargs=(cfg, str(out)))
        results = pool.imap(_work, tasks)
    try:
        for (n, _frames), recs in zip(tasks, results):
            for r in recs:
                writers[n].add_frame(
                    r["frame_id"],
                    r["timestamp_us"],
                    r["position"],
                    r["quaternion"],
                    r["region"],
                    images=None,
                    has_scan=True,
                    extras=r["extras"],
                )
            bar.update(len(recs))
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
        _STATE = None
    t_render = time.perf_counter() - t1
    for w in writers.values():
        w.finalize()
    stats = {
        "frames": total,
        "build_s": round(t_build, 2),
        "render_s": round(t_render, 2),
        "frames_per_s": round(total / max(t_render, 1e-9), 2),
        "workers": workers,
    }
    meta = {
        "generator": "bevpr.data.synthetic",
        "key": dataset_key(cfg),
        "config": cfg,
        "regions": {k: list(v) for k, v in state.town.regions.items()},
        "route_length_m": round(float(state.town.route_s[-1]), 1),
        "frames": {n: len(ctx.traj.s) for n, ctx in state.sessions.items()},
        "render_extrinsics": {n: ctx.T_body_cam_render.tolist() for n, ctx in state.sessions.items()},
        "camera_time_offsets_s": {n: ctx.time_offsets.tolist() for n, ctx in state.sessions.items()},
        "stats": stats,
        "complete": True,
    }
    write_dataset_manifest(out, "synthetic", list(state.sessions), **meta)
    return stats


def prepare_synthetic(data_cfg: Mapping, options: Mapping | None = None) -> Path:
    """Generate (or reuse) the synthetic dataset described by ``data_cfg``; returns its root.

    ``options``: ``overwrite`` (regenerate even when complete), ``workers`` (processes, default 2),
    ``preview`` (write ``preview.png``, a contact sheet of one frame, into the dataset root).
    """
    options = _plain(options or {})
    cfg = synthetic_config(data_cfg)
    key = dataset_key(cfg)
    base = Path(str(_plain(data_cfg)["root"]))
    root = base / key
    if not is_complete(root) or options.get("overwrite", False):
        base.mkdir(parents=True, exist_ok=True)
        tmp = base / f".{key}.tmp-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        workers = int(options.get("workers", 2) or 1)
        log.info(
            "generating synthetic dataset %s (%s world, rig %s) with %d worker(s)",
            key,
            cfg["world"]["size"],
            cfg["rig"],
            workers,
        )
        try:
            stats = generate(cfg, tmp, workers=workers)
            if root.exists():
                shutil.rmtree(root)
            os.replace(tmp, root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        log.info("synthetic dataset %s: %s", root, stats)
    if options.get("preview", False):
        from bevpr.data.synthetic.preview import write_contact_sheet

        path = write_contact_sheet(root, float(_plain(data_cfg).get("bev_range", 32.0)))
        log.info("preview written to %s", path)
    return root


def ensure_synthetic(data_cfg: Mapping, workers: int | None = None) -> Path:
    """The cached dataset root for ``data_cfg``, generating it first when it is not complete."""
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    return prepare_synthetic(data_cfg, {"workers": workers})
