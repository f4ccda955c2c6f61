"""Render the synthetic world: per-session state and one frame.

:func:`build_state` builds the town, the rig and the requested sessions' plans and objects from a
:func:`~bevpr.data.synthetic.cache.synthetic_config`; :func:`render_frame` renders one frame. Whole
(session, region) units are written by :mod:`bevpr.data.synthetic.workers`; caching and dataset
roots are in :mod:`bevpr.data.synthetic.store`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bevpr.data.format import RigCalibration
from bevpr.data.synthetic.faults import camera_time_offsets, perturbed_extrinsics
from bevpr.data.synthetic.objects import Movers, merge_scenes, session_static_scene
from bevpr.data.synthetic.render import Appearance, Textures, render_camera, render_lidar, shadow_raster
from bevpr.data.synthetic.rigs import build_rig
from bevpr.data.synthetic.scene import Scene
from bevpr.data.synthetic.sessions import Trajectory, make_appearance, name_seed, plan_trajectory
from bevpr.data.synthetic.world import Town, build_town
from bevpr.geometry.transforms import make_se3, matrix_to_quat, rot_z, transform_points


@dataclass
class SessionContext:
    name: str
    spec: dict
    traj: Trajectory
    regions: np.ndarray  # (N,) str region label per frame (by route arc length)
    static: Scene
    movers: Movers
    appearance: Appearance
    T_body_cam_render: np.ndarray  # (V, 4, 4) perturbed extrinsics used for rendering
    time_offsets: np.ndarray  # (V,) seconds
    textures: Textures  # world textures + this session's ground shadows
    lidar: dict  # the world's LiDAR settings with this session's weather (max_range, dropout)

    def frames_in(self, region: str) -> np.ndarray:
        """Frame indices (ascending) labelled ``region``."""
        return np.flatnonzero(self.regions == region)


@dataclass
class WorldState:
    cfg: dict
    town: Town
    rig: RigCalibration
    sessions: dict[str, SessionContext]


def build_session(cfg: dict, town: Town, rig: RigCalibration, name: str) -> SessionContext:
    """Plan and objects of one session (its random streams: ``random_stream`` and the world seed)."""
    seed, world = cfg["seed"], cfg["world"]
    spec = world["sessions"][name]
    stream = name_seed(str(spec.get("random_stream") or name))
    rng = np.random.default_rng([seed, stream, 1])
    traj = plan_trajectory(town, spec, world, rng)
    static = session_static_scene(town, spec, seed, rng)
    movers = Movers.sample(town, spec, rng)
    app = make_appearance(spec, rng)
    T_render = perturbed_extrinsics(rig.extrinsics().astype(np.float64), spec["faults"], seed)
    tex = Textures(town.atlas, town.ground, shadow_raster(static, app.sun_dir, town.ground))
    offsets = camera_time_offsets(len(rig.cameras), spec["faults"], seed)
    weather = spec.get("lidar") or {}
    lidar = dict(world["lidar"], dropout=float(weather.get("dropout") or 0.0))
    if weather.get("max_range") is not None:
        lidar["max_range"] = min(float(weather["max_range"]), float(lidar["max_range"]))
    regions = town.region_of_s(traj.s)
    return SessionContext(name, spec, traj, regions, static, movers, app, T_render, offsets, tex, lidar)


def build_state(cfg: dict, sessions: Sequence[str] | None = None) -> WorldState:
    """The town, the rig and the named sessions (default: all) of a synthetic config."""
    town = build_town(cfg["world"], cfg["seed"])
    rig = build_rig(cfg["rig"], cfg["image_size"], cfg["world"]["lidar"])
    names = list(cfg["world"]["sessions"]) if sessions is None else list(sessions)
    return WorldState(cfg, town, rig, {n: build_session(cfg, town, rig, n) for n in names})


def body_pose(xy: np.ndarray, yaw: float) -> np.ndarray:
    """``T_map_body`` (4, 4) of a body on the ground (z = 0, level) at ``xy`` with heading ``yaw``."""
    return make_se3(rot_z(yaw), [float(xy[0]), float(xy[1]), 0.0])


def render_frame(state: WorldState, session: str, i: int) -> tuple[dict[str, np.ndarray], np.ndarray, dict]:
    """Render frame ``i`` of ``session`` -> (camera name -> RGB uint8, scan (N, 4) body frame, record)."""
    ctx = state.sessions[session]
    tr = ctx.traj
    seed = state.cfg["seed"]
    rng = np.random.default_rng([seed, name_seed(str(ctx.spec.get("random_stream") or session)), 3, i])
    t = float(tr.time[i])
    T_map_body = body_pose(tr.xy[i], tr.yaw[i])
    vis = float(state.cfg["world"].get("view_distance", 90.0))
    scene = merge_scenes(ctx.static.near(tr.xy[i], vis + 12.0), ctx.movers.scene_at(t, tr.xy[i]))
    H, W = state.cfg["image_size"]
    images = {}
    gain = float(rng.uniform(0.94, 1.06))
    for k, cam in enumerate(state.rig.cameras):
        dt = float(ctx.time_offsets[k])
        T_mb = body_pose(*tr.pose_at(i, dt)) if dt != 0.0 else T_map_body
        images[cam.name] = render_camera(
            scene, ctx.textures, ctx.appearance, cam.K, T_mb @ ctx.T_body_cam_render[k], (H, W), rng,
            max_distance=vis, gain=gain,
        )[0]  # fmt: skip
    T_bl = state.rig.T_body_lidar
    pts = render_lidar(scene, ctx.textures, ctx.appearance, T_map_body @ T_bl, ctx.lidar, rng)
    if ctx.lidar["dropout"] > 0:  # weather: returns lost at random
        pts = pts[rng.random(len(pts)) >= ctx.lidar["dropout"]]
    scan = np.concatenate([transform_points(T_bl, pts[:, :3].astype(np.float64)), pts[:, 3:]], axis=1).astype(
        np.float32
    )
    rec = {
        "frame_id": i,
        "timestamp_us": int(round(t * 1e6)),
        "position": [float(tr.xy[i, 0]), float(tr.xy[i, 1]), 0.0],
        "quaternion": matrix_to_quat(T_map_body[:3, :3]).tolist(),
        "region": str(ctx.regions[i]),
        "extras": {
            "reversed": int(tr.direction[i] < 0),
            "chunk": int(tr.chunk[i]),
            "route_s": f"{tr.s[i]:.2f}",
            "speed": f"{tr.speed[i]:.2f}",
        },
    }
    return images, scan, rec
