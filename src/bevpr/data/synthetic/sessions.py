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

from bevpr.data.synthetic.render import Appearance
from bevpr.data.synthetic.scene import Mat, Scene, Table, make_table
from bevpr.data.synthetic.textures import FOLIAGE_SCALE
from bevpr.data.synthetic.world import Town
from bevpr.geometry.transforms import make_se3, rot_x, rot_y, rot_z

SESSION_DEFAULTS: dict = {
    "reversed_fraction": 0.0,
    "lateral_offset_m": 0.8,  # amplitude of the smooth lateral offset
    "speed_variation": 0.25,  # relative amplitude of the speed change
    "speed_mps": 6.0,
    "yaw_wobble_deg": 2.0,
    "structure_change": 0.5,  # fraction of parked cars / small objects resampled vs the base world
    "season": "summer",
    "moving_cars": 10,
    "pedestrians": 14,
    "appearance": "auto",  # a mapping of Appearance fields, or "auto": random from the seed
    "faults": {"rot_sigma_deg": 0.0, "trans_sigma_m": 0.0, "time_offset_s": 0.0},
}

CAR_COLORS = np.array(
    [[0.8, 0.1, 0.1], [0.1, 0.2, 0.6], [0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.55], [0.8, 0.7, 0.2],
     [0.2, 0.45, 0.25], [0.6, 0.3, 0.1], [0.85, 0.85, 0.8], [0.3, 0.3, 0.35]],
    np.float32,
)  # fmt: skip
SMALL_COLORS = np.array([[0.2, 0.35, 0.2], [0.3, 0.3, 0.32], [0.15, 0.25, 0.55], [0.6, 0.45, 0.25]], np.float32)


def name_seed(name: str) -> int:
    """Stable 31-bit integer of a session name (for seeding)."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def session_specs(world: Mapping) -> dict[str, dict]:
    """Session name -> full spec (SESSION_DEFAULTS overridden by ``data.world.sessions.<name>``), in
    config order, plus ``extra_queries`` auto sessions ``query2``, ``query3``, ..."""
    sessions = dict(world.get("sessions") or {})
    if not sessions:
        raise ValueError("data.world.sessions must name at least one session (e.g. db and query)")
    out = {}
    for name, spec in sessions.items():
        if spec is None:
            continue
        full = {**SESSION_DEFAULTS, **dict(spec)}
        full["faults"] = {**SESSION_DEFAULTS["faults"], **dict(spec.get("faults") or {})}
        unknown = set(spec) - set(SESSION_DEFAULTS)
        if unknown:
            raise ValueError(
                f"data.world.sessions.{name}: unknown key(s) {sorted(unknown)}; known: {sorted(SESSION_DEFAULTS)}"
            )
        f = float(full["reversed_fraction"])
        if not 0.0 <= f <= 1.0:
            raise ValueError(f"data.world.sessions.{name}.reversed_fraction must be in [0, 1], got {f}")
        out[str(name)] = full
    k = 2
    for _ in range(int(world.get("extra_queries", 0) or 0)):
        while f"query{k}" in out:
            k += 1
        base = dict(out.get("query", SESSION_DEFAULTS))
        base["appearance"] = "auto"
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
    mid_xy = np.stack([np.interp(mid, town.route_s, town.route_xy[:, k]) for k in range(2)], axis=1)
    chunk_region = town.region_of(mid_xy)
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


# --------------------------------------------------------------------------------------------- objects
def car_rows(x: float, y: float, axis: int, length: float, width: float, color, z0: float = 0.0) -> list[dict]:
    """Body and cabin boxes of a car centred at (x, y), long side along map x (axis 0) or y (axis 1)."""
    hl, hw = length / 2, width / 2
    ext = np.array([hl, hw]) if axis == 0 else np.array([hw, hl])
    body = {
        "lo": (x - ext[0], y - ext[1], z0 + 0.25),
        "hi": (x + ext[0], y + ext[1], z0 + 0.95),
        "mat": Mat.CAR,
        "color0": color,
    }
    cab = np.array([hl * 0.5, hw * 0.9]) if axis == 0 else np.array([hw * 0.9, hl * 0.5])
    off = np.array([-0.15 * length, 0.0]) if axis == 0 else np.array([0.0, -0.15 * length])
    cabin = {
        "lo": (x + off[0] - cab[0], y + off[1] - cab[1], z0 + 0.95),
        "hi": (x + off[0] + cab[0], y + off[1] + cab[1], z0 + 1.45),
        "mat": Mat.GLASS,
        "color0": (0.12, 0.14, 0.17),
    }
    return [body, cabin]


def _objects_state(n: int, rng_base, rng_sess, change: float, occupancy: float):
    """Occupancy (n,) and per-object random parameters (n, 4): base world, resampled on ``change``."""
    occ = rng_base.random(n) < occupancy
    par = rng_base.random((n, 4))
    changed = rng_sess.random(n) < change
    occ2 = rng_sess.random(n) < occupancy
    par2 = rng_sess.random((n, 4))
    occ = np.where(changed, occ2, occ)
    par = np.where(changed[:, None], par2, par)
    return occ, par


def session_static_scene(town: Town, spec: Mapping, seed: int, rng: np.random.Generator) -> Scene:
    """Static world plus this session's parked cars and small objects, with seasonal foliage."""
    change = float(spec["structure_change"])
    rng_base = np.random.default_rng([seed, 21])
    occ, par = _objects_state(len(town.parking), rng_base, rng, change, 0.55)
    rows: list[dict] = []
    for (x, y, axis), o, p in zip(town.parking, occ, par):
        if not o:
            continue
        shift = (p[3] - 0.5) * 1.2
        x2, y2 = (x + shift, y) if axis == 0 else (x, y + shift)
        rows += car_rows(x2, y2, int(axis), 3.8 + p[0], 1.7 + 0.2 * p[1], CAR_COLORS[int(p[2] * len(CAR_COLORS))])
    rng_base2 = np.random.default_rng([seed, 22])
    occ, par = _objects_state(len(town.small_spots), rng_base2, rng, change, 0.7)
    cyl_rows: list[dict] = []
    for (x, y), o, p in zip(town.small_spots, occ, par):
        if not o:
            continue
        col = SMALL_COLORS[int(p[2] * len(SMALL_COLORS))]
        if p[0] < 0.5:  # bin
            cyl_rows.append(
                {
                    "cxy": (x, y),
                    "r": 0.28 + 0.1 * p[1],
                    "z0": 0.0,
                    "z1": 0.9 + 0.3 * p[3],
                    "mat": Mat.PLAIN,
                    "color0": col,
                }
            )
        else:  # crate / bench / electrical box
            w = 0.5 + 1.2 * p[1]
            rows.append(
                {
                    "lo": (x - w / 2, y - w / 2, 0.0),
                    "hi": (x + w / 2, y + w / 2, 0.5 + 0.9 * p[3]),
                    "mat": Mat.PLAIN,
                    "color0": col,
                }
            )
    ell = town.ellipsoids
    scale = FOLIAGE_SCALE[str(spec["season"])]
    cols = {k: v.copy() for k, v in ell.cols.items()}
    f = town.foliage
    cols["radii"][f] *= scale
    if scale < 1:  # keep canopies at their height, shrink them around the centre
        cols["c"][f, 2] = np.maximum(cols["c"][f, 2], 0.2)
    return Scene(
        boxes=Table.concat("boxes", [town.boxes, make_table("boxes", rows)]),
        cylinders=Table.concat("cylinders", [town.cylinders, make_table("cylinders", cyl_rows)]),
        ellipsoids=Table("ellipsoids", cols),
    )


@dataclass
class Movers:
    """Moving cars (on road lanes) and pedestrians (on sidewalks), ping-ponging along segments."""

    car_seg: np.ndarray  # (C, 4) lane segment x0, y0, x1, y1
    car_speed: np.ndarray  # (C,) m/s
    car_phase: np.ndarray  # (C,) metres
    car_par: np.ndarray  # (C, 3)
    ped_seg: np.ndarray
    ped_speed: np.ndarray
    ped_phase: np.ndarray
    ped_par: np.ndarray

    @staticmethod
    def sample(town: Town, spec: Mapping, rng: np.random.Generator) -> Movers:
        nc, npd = int(spec["moving_cars"]), int(spec["pedestrians"])
        roads = town.roads
        ri = rng.integers(len(roads), size=nc)
        side = rng.choice([-1.0, 1.0], size=nc)
        seg = roads[ri, :4].copy()
        horiz = np.abs(seg[:, 3] - seg[:, 1]) < 1e-6
        off = side * 1.9
        seg[:, 1] += np.where(horiz, off, 0)
        seg[:, 3] += np.where(horiz, off, 0)
        seg[:, 0] += np.where(horiz, 0, off)
        seg[:, 2] += np.where(horiz, 0, off)
        walk = town.sidewalk_paths
        wi = rng.integers(len(walk), size=npd) if len(walk) else np.zeros(0, int)
        return Movers(
            car_seg=seg,
            car_speed=rng.uniform(3, 9, nc),
            car_phase=rng.uniform(0, 500, nc),
            car_par=rng.random((nc, 3)),
            ped_seg=walk[wi] if len(walk) else np.zeros((0, 4)),
            ped_speed=rng.uniform(0.8, 1.6, npd),
            ped_phase=rng.uniform(0, 500, npd),
            ped_par=rng.random((npd, 3)),
        )

    @staticmethod
    def _positions(seg: np.ndarray, speed: np.ndarray, phase: np.ndarray, t: float) -> np.ndarray:
        L = np.maximum(np.linalg.norm(seg[:, 2:] - seg[:, :2], axis=1), 1e-6)
        d = np.mod(phase + speed * t, 2 * L)
        d = np.where(d > L, 2 * L - d, d)
        return seg[:, :2] + (seg[:, 2:] - seg[:, :2]) * (d / L)[:, None]

    def scene_at(self, t: float, ego_xy: np.ndarray) -> Scene:
        """Primitives of all movers at time ``t`` s, dropping those within reach of the ego rig."""
        boxes: list[dict] = []
        cyl: list[dict] = []
        ell: list[dict] = []
        pc = self._positions(self.car_seg, self.car_speed, self.car_phase, t)
        for (x, y), seg, p in zip(pc, self.car_seg, self.car_par):
            if np.hypot(x - ego_xy[0], y - ego_xy[1]) < 6.0:
                continue
            axis = 0 if abs(seg[3] - seg[1]) < 1e-6 else 1
            boxes += car_rows(x, y, axis, 3.8 + p[0], 1.8, CAR_COLORS[int(p[1] * len(CAR_COLORS))])
        pp = self._positions(self.ped_seg, self.ped_speed, self.ped_phase, t)
        for (x, y), p in zip(pp, self.ped_par):
            if np.hypot(x - ego_xy[0], y - ego_xy[1]) < 2.5:
                continue
            h = 1.5 + 0.35 * p[0]
            cyl.append(
                {
                    "cxy": (x, y),
                    "r": 0.22,
                    "z0": 0.0,
                    "z1": h - 0.25,
                    "mat": Mat.SKIN,
                    "color0": CAR_COLORS[int(p[1] * len(CAR_COLORS))] * 0.7,
                    "color1": CAR_COLORS[int(p[2] * len(CAR_COLORS))],
                }
            )
            ell.append(
                {"c": (x, y, h - 0.12), "radii": (0.12, 0.12, 0.14), "mat": Mat.SKIN, "color0": (0.8, 0.62, 0.5)}
            )
        return Scene(make_table("boxes", boxes), make_table("cylinders", cyl), make_table("ellipsoids", ell))


def merge_scenes(a: Scene, b: Scene) -> Scene:
    return Scene(
        Table.concat("boxes", [a.boxes, b.boxes]),
        Table.concat("cylinders", [a.cylinders, b.cylinders]),
        Table.concat("ellipsoids", [a.ellipsoids, b.ellipsoids]),
        ground=a.ground,
    )


# --------------------------------------------------------------------------------------------- faults
def perturbed_extrinsics(T_body_cam: np.ndarray, faults: Mapping, rng: np.random.Generator) -> np.ndarray:
    """Render-time extrinsics (V, 4, 4): each nominal ``T_body_cam`` (V, 4, 4) composed with a random
    rotation (roll, pitch, yaw ~ N(0, rot_sigma_deg)) in the camera frame and a body-frame translation
    ~ N(0, trans_sigma_m) per axis. The dataset records the nominal ones."""
    rs = np.deg2rad(float(faults.get("rot_sigma_deg", 0.0)))
    ts = float(faults.get("trans_sigma_m", 0.0))
    out = np.array(T_body_cam, dtype=np.float64, copy=True)
    for v in range(len(out)):
        a = rng.normal(0.0, rs, 3) if rs > 0 else np.zeros(3)
        t = rng.normal(0.0, ts, 3) if ts > 0 else np.zeros(3)
        dR = make_se3(rot_z(a[2]) @ rot_y(a[1]) @ rot_x(a[0]), [0, 0, 0])
        out[v] = out[v] @ dR
        out[v, :3, 3] += t
    return out


def camera_time_offsets(num_cameras: int, faults: Mapping) -> np.ndarray:
    """Per-camera capture delay (V,) seconds: camera k renders at t + k * time_offset_s."""
    return np.arange(num_cameras) * float(faults.get("time_offset_s", 0.0))
