"""Sessions: trajectories over the route, appearance, structural change, moving objects, faults.

Every session drives the town's route. The route is cut into chunks of ``chunk_length`` metres; a
session with ``reversed_fraction`` f drives round(f * n) of the chunks of every region (train, val,
test, buffer) backwards (heading + 180 deg), so revisits in the opposite direction exist in every
region. Positions get a smooth lateral offset (metres, left of the route direction) and speed
varies smoothly, so frames are irregularly spaced around ``frame_spacing``.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bevpr.data.synthetic.faults import FAULT_DEFAULTS
from bevpr.data.synthetic.render import Appearance
from bevpr.data.synthetic.world import Town

SESSION_DEFAULTS: dict = {
    "reversed_fraction": 0.0,
    "lateral_offset_m": 0.8,  # amplitude of the smooth lateral offset
    "speed_variation": 0.25,  # relative amplitude of the speed change
    "speed_mps": 6.0,
    "yaw_wobble_deg": 2.0,
    "structure_change": 0.5,  # fraction of parked cars / small objects resampled vs the base world
    "parked_occupancy": 0.55,  # fraction of parking spots with a car
    "construction": 0.0,  # fraction of buildings turned into construction sites (demolished / scaffolded)
    "season": "summer",
    "moving_cars": 10,
    "pedestrians": 14,
    "appearance": "auto",  # a mapping of Appearance fields, or "auto": random from the seed
    "lidar": {"dropout": 0.0, "max_range": None},  # weather: returns dropped at random, shorter range (m)
    "faults": dict(FAULT_DEFAULTS),
    "random_stream": None,  # name whose random draws (route, objects, movers, noise) this session uses
}
MAPPING_KEYS = ("appearance", "lidar", "faults")


def name_seed(name: str) -> int:
    """Stable 31-bit integer of a session name (for seeding)."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _merge(base: Mapping, over: Mapping) -> dict:
    """``base`` overridden by ``over``; the mapping-valued keys (appearance, lidar, faults) merge one level."""
    out = dict(base)
    for k, v in over.items():
        if k in MAPPING_KEYS and isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = {**out[k], **v}
        else:
            out[k] = v
    return out


def _resolve_spec(name: str, raw: Mapping, sessions: Mapping, seen: tuple[str, ...] = ()) -> dict:
    spec = dict(raw or {})
    unknown = set(spec) - set(SESSION_DEFAULTS) - {"base"}
    if unknown:
        raise ValueError(
            f"data.world.sessions.{name}: unknown key(s) {sorted(unknown)}; known: {sorted([*SESSION_DEFAULTS, 'base'])}"
        )
    base = spec.pop("base", None)
    if base is None:
        full = _merge(SESSION_DEFAULTS, spec)
        full["random_stream"] = full["random_stream"] or name
    else:
        if base not in sessions or sessions[base] is None:
            raise ValueError(f"data.world.sessions.{name}.base: unknown session '{base}'; known: {sorted(sessions)}")
        if base in seen:
            raise ValueError(f"data.world.sessions.{name}.base: circular ({' -> '.join([*seen, base])})")
        full = _merge(_resolve_spec(base, sessions[base], sessions, (*seen, name)), spec)
    for k in MAPPING_KEYS:
        if isinstance(full[k], Mapping):
            full[k] = dict(full[k])
    unknown = set(full["faults"]) - set(FAULT_DEFAULTS)
    if unknown:
        raise ValueError(
            f"data.world.sessions.{name}.faults: unknown key(s) {sorted(unknown)}; known: {sorted(FAULT_DEFAULTS)}"
        )
    f = float(full["reversed_fraction"])
    if not 0.0 <= f <= 1.0:
        raise ValueError(f"data.world.sessions.{name}.reversed_fraction must be in [0, 1], got {f}")
    return full


def session_specs(world: Mapping) -> dict[str, dict]:
    """Session name -> full spec, in config order: ``SESSION_DEFAULTS`` overridden by
    ``data.world.sessions.<name>``; a spec with ``base: <other>`` starts from the other session's full
    spec (and its random stream: the same route, parked cars and movers, so only what it overrides
    differs, frame by frame). Plus ``extra_queries`` auto sessions ``query2``, ``query3``, ..."""
    sessions = dict(world.get("sessions") or {})
    if not sessions:
        raise ValueError("data.world.sessions must name at least one session (e.g. db and query)")
    out = {str(n): _resolve_spec(str(n), s, sessions) for n, s in sessions.items() if s is not None}
    k = 2
    for _ in range(int(world.get("extra_queries", 0) or 0)):
        while f"query{k}" in out:
            k += 1
        base = dict(out.get("query", SESSION_DEFAULTS))
        base["appearance"] = "auto"
        base["random_stream"] = f"query{k}"
        out[f"query{k}"] = base
        k += 1
    return out


def make_appearance(spec: Mapping, rng: np.random.Generator) -> Appearance:
    """Appearance of a session: explicit fields, or drawn at random when ``appearance: auto``."""
    a = spec.get("appearance", "auto")
    season = str(spec.get("season", "summer"))
    if a == "auto" or a is None:
        return Appearance(
            brightness=float(rng.uniform(0.6, 1.15)),
            cast=tuple(float(v) for v in rng.uniform(0.85, 1.12, 3)),
            sun_azimuth_deg=float(rng.uniform(0, 360)),
            sun_elevation_deg=float(rng.uniform(15, 65)),
            ambient=float(rng.uniform(0.35, 0.6)),
            sun=float(rng.uniform(0.3, 0.75)),
            noise_sigma=float(rng.uniform(0.01, 0.035)),
            fog_distance=float(rng.uniform(60, 150)),
            season=season,
        )
    if not isinstance(a, Mapping):
        raise ValueError(f"data.world.sessions.*.appearance must be 'auto' or a mapping, got {a!r}")
    fields = {k: (tuple(v) if isinstance(v, list | tuple) else v) for k, v in dict(a).items()}
    return Appearance(**fields, season=season)


def smooth_noise(rng: np.random.Generator, wavelengths: tuple[float, float] = (12.0, 60.0), terms: int = 4):
    """A smooth random function f(x) in [-1, 1] (sum of sines with random wavelengths and phases)."""
    lam = rng.uniform(*wavelengths, terms)
    ph = rng.uniform(0, 2 * np.pi, terms)
    amp = rng.uniform(0.5, 1.0, terms)
    amp = amp / amp.sum()

    def f(x):
        x = np.asarray(x, dtype=np.float64)
        return np.sum(amp[:, None] * np.sin(2 * np.pi * x.reshape(1, -1) / lam[:, None] + ph[:, None]), axis=0).reshape(
            x.shape
        )

    return f


@dataclass
class Trajectory:
    """Frames of a session along the route.

    Attributes (N frames): ``s`` route arc length (m); ``direction`` +1 forward / -1 reversed;
    ``chunk`` chunk id; ``time`` seconds; ``speed`` m/s. ``xy`` (N, 2) and ``yaw`` (N,) (radians,
    CCW from map +x) of the body. ``chunk_bounds`` (C, 2) route arc-length interval per chunk.
    """

    s: np.ndarray
    direction: np.ndarray
    chunk: np.ndarray
    time: np.ndarray
    speed: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    chunk_bounds: np.ndarray
    lateral: object
    wobble: object
    town: Town

    def pose_at(self, i: int, dt: float) -> tuple[np.ndarray, float]:
        """Body (xy (2,), yaw) ``dt`` seconds after frame ``i`` along the same chunk (clamped)."""
        a, b = self.chunk_bounds[self.chunk[i]]
        s = float(np.clip(self.s[i] + self.direction[i] * self.speed[i] * dt, a, b - 1e-3))
        xy, yaw = route_pose(self.town, np.array([s]), np.array([self.direction[i]]), self.lateral, self.wobble)
        return xy[0], float(yaw[0])


def route_pose(town: Town, s: np.ndarray, direction: np.ndarray, lateral, wobble) -> tuple[np.ndarray, np.ndarray]:
    """Body xy (N, 2) and yaw (N,) at route arc lengths ``s`` driven in ``direction`` (+-1)."""
    rs, rxy = town.route_s, town.route_xy
    x = np.interp(s, rs, rxy[:, 0])
    y = np.interp(s, rs, rxy[:, 1])
    ds = 1.0
    x2 = np.interp(s + ds, rs, rxy[:, 0]) - np.interp(s - ds, rs, rxy[:, 0])
    y2 = np.interp(s + ds, rs, rxy[:, 1]) - np.interp(s - ds, rs, rxy[:, 1])
    heading = np.arctan2(y2, x2)
    left = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    xy = np.stack([x, y], axis=1) + lateral(s)[:, None] * left
    yaw = heading + np.where(direction < 0, np.pi, 0.0) + wobble(s)
    return xy, np.arctan2(np.sin(yaw), np.cos(yaw))


def plan_trajectory(town: Town, spec: Mapping, world: Mapping, rng: np.random.Generator) -> Trajectory:
    """Frames of one session (see module docstring)."""
    L = float(town.route_s[-1])
    spacing = float(world["frame_spacing"])
    chunk_len = float(world.get("chunk_length", 25.0))
    n_chunks = max(1, int(round(L / chunk_len)))
    edges = np.linspace(0.0, L, n_chunks + 1)
    bounds = np.stack([edges[:-1], edges[1:]], axis=1)
    mid = bounds.mean(axis=1)
    chunk_region = town.region_of_s(mid)
    frac = float(spec["reversed_fraction"])
    reverse = np.zeros(n_chunks, dtype=bool)
    if frac > 0:
        for r in np.unique(chunk_region):
            idx = np.flatnonzero(chunk_region == r)
            k = int(round(frac * len(idx)))
            if r in ("val", "test") and k == 0:
                k = 1
            reverse[rng.permutation(idx)[:k]] = True
    lat_amp = float(spec["lateral_offset_m"])
    lat_fn = smooth_noise(rng, (15.0, 70.0))
    lat_max = float(world.get("max_lateral_offset", 1.0))

    def lateral(s):
        return np.clip(lat_amp * lat_fn(s), -lat_max, lat_max)

    wob_fn = smooth_noise(rng, (8.0, 30.0))
    wob_amp = np.deg2rad(float(spec["yaw_wobble_deg"]))

    def wobble(s):
        return wob_amp * wob_fn(s)

    v0 = float(spec["speed_mps"])
    dt = spacing / v0
    var = float(spec["speed_variation"])
    speed_fn = smooth_noise(rng, (20.0, 80.0))
    s_list, d_list, c_list, t_list, v_list = [], [], [], [], []
    t = 0.0
    for c in range(n_chunks):
        a, b = bounds[c]
        direction = -1.0 if reverse[c] else 1.0
        pos = rng.uniform(0.0, spacing)  # distance driven inside the chunk
        while pos < b - a:
            s = b - pos if direction < 0 else a + pos
            v = v0 * (1.0 + var * float(speed_fn(np.array([s]))[0]))
            s_list.append(s)
            d_list.append(direction)
            c_list.append(c)
            t_list.append(t)
            v_list.append(v)
            pos += v * dt
            t += dt
        t += 2.0  # gap between chunks (a new pass)
    s_arr = np.array(s_list)
    d_arr = np.array(d_list)
    xy, yaw = route_pose(town, s_arr, d_arr, lateral, wobble)
    return Trajectory(
        s=s_arr,
        direction=d_arr,
        chunk=np.array(c_list),
        time=np.array(t_list),
        speed=np.array(v_list),
        xy=xy,
        yaw=yaw,
        chunk_bounds=bounds,
        lateral=lateral,
        wobble=wobble,
        town=town,
    )
