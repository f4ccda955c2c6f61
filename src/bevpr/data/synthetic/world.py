"""The procedural town: layout, regions, roads, route; static objects and ground come from
:mod:`~bevpr.data.synthetic.town_objects` and :mod:`~bevpr.data.synthetic.ground`.

Layout (map frame, metres, z up). Regions ``train``, ``val`` and ``test`` are laid out along +x,
each a grid of ``region_blocks[name]`` x ``rows`` city blocks of side ``block``, with one ring of
outer cells (buildings, parks, lots) around it. Between two regions lies a buffer of
``buffer_length`` metres of open land crossed by one connecting road. The route (driven by every
session) enters each region from the west, loops around its perimeter, crosses it along the middle
road (``rows = 2``; along y = 0 for ``rows = 1``) and leaves east along the connecting road.

Region labels are by **route arc length**: a frame's region is the region whose route interval
(:attr:`Town.region_s`) contains its ``s``, otherwise ``buffer``; so a place gets the same label in
every session, whatever the lateral offset. The buffer is at least twice the farthest sensor reach
(``max(view_distance, lidar.max_range)``) plus the corner and lateral margins: nothing (no object,
no ground texel) is within reach of both a frame of one region and a frame of another.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from bevpr.data.synthetic.ground import paint_ground
from bevpr.data.synthetic.scene import Table, make_table
from bevpr.data.synthetic.textures import FacadeAtlas, GroundMap, make_facade_atlas
from bevpr.data.synthetic.town_objects import TownObjects

REGION_ORDER = ("train", "val", "test")
CORNER_SIGMA = 2.0  # metres; Gaussian smoothing of the route's corners
REGION_TOLERANCE = 3.0  # metres beyond a region's first / last road still on its route interval (corners)

# Knobs that a size preset fills when the config leaves them null (see conf/data/synthetic.yaml).
SIZE_PRESETS: dict[str, dict] = {
    "default": {
        "block": 22.0,
        "rows": 2,
        "region_blocks": {"train": 3, "val": 2, "test": 9},
        "frame_spacing": 1.0,
        "lidar_azimuth_resolution_deg": 1.0,
    },
    "tiny": {
        "block": 18.0,
        "rows": 1,
        "region_blocks": {"train": 2, "val": 1, "test": 1},
        "frame_spacing": 2.0,
        "lidar_azimuth_resolution_deg": 2.0,
    },
}


def sensor_reach(params: dict) -> float:
    """Farthest distance (metres) at which any sensor sees structure: camera haze end or LiDAR range."""
    lidar = params.get("lidar") or {}
    return max(float(params.get("view_distance", 90.0)), float(lidar.get("max_range") or 60.0))


def min_buffer_length(params: dict) -> float:
    """Shortest buffer (metres) for which no point is within sensor reach of two regions' frames."""
    margin = REGION_TOLERANCE + float(params.get("max_lateral_offset", 1.0))
    return 2.0 * (sensor_reach(params) + margin)


@dataclass
class Town:
    """Static world. ``route_xy`` (N, 2) is the smoothed route sampled every 0.1 m, ``route_s`` (N,) its
    arc length. ``regions``: name -> (x_min, x_max) of its road grid; ``region_s``: name -> (s_min,
    s_max) of its route interval. ``roads``: (S, 5) rows x0, y0, x1, y1, width of axis-aligned road
    segments. ``parking`` (P, 3): x, y, axis (0 road along x, 1 along y). ``small_spots`` (Q, 2):
    sidewalk spots for bins / crates. ``foliage`` (E,) bool marks ellipsoids that are tree canopies or
    bushes (seasonal foliage)."""

    boxes: Table
    cylinders: Table
    ellipsoids: Table
    foliage: np.ndarray
    atlas: FacadeAtlas
    ground: GroundMap
    roads: np.ndarray
    parking: np.ndarray
    small_spots: np.ndarray
    sidewalk_paths: np.ndarray
    route_xy: np.ndarray
    route_s: np.ndarray
    regions: dict[str, tuple[float, float]]
    region_s: dict[str, tuple[float, float]]
    params: dict = field(default_factory=dict)

    def region_of_s(self, s: np.ndarray) -> np.ndarray:
        """Region name (N,) str of route arc lengths ``s`` (N,) metres (``buffer`` outside every region)."""
        s = np.asarray(s, dtype=np.float64)
        out = np.full(s.shape, "buffer", dtype=object)
        for name, (a, b) in self.region_s.items():
            out[(s >= a) & (s <= b)] = name
        return out.astype(str)


def resolve_world_params(world_cfg: dict) -> dict:
    """World config (the ``data.world`` mapping) with the size preset applied to null knobs."""
    cfg = dict(world_cfg or {})
    size = cfg.get("size", "default") or "default"
    if size not in SIZE_PRESETS:
        raise ValueError(f"data.world.size must be one of {sorted(SIZE_PRESETS)}, got '{size}'")
    for k, v in SIZE_PRESETS[size].items():
        if cfg.get(k) is None:
            cfg[k] = v
    cfg["size"] = size
    lidar = dict(cfg.get("lidar") or {})
    if lidar.get("azimuth_resolution_deg") is None:
        lidar["azimuth_resolution_deg"] = cfg["lidar_azimuth_resolution_deg"]
    cfg["lidar"] = lidar
    cfg.pop("lidar_azimuth_resolution_deg", None)
    rb = dict(cfg["region_blocks"])
    for r in REGION_ORDER:
        if int(rb.get(r, 0)) < 1:
            raise ValueError(f"data.world.region_blocks.{r} must be >= 1, got {rb.get(r)}")
    cfg["region_blocks"] = {r: int(rb[r]) for r in REGION_ORDER}
    if int(cfg["rows"]) not in (1, 2):
        raise ValueError(f"data.world.rows must be 1 or 2, got {cfg['rows']}")
    need = min_buffer_length(cfg)
    if cfg.get("buffer_length") is None:
        cfg["buffer_length"] = float(np.ceil(need))
    elif float(cfg["buffer_length"]) < need:
        raise ValueError(
            f"data.world.buffer_length={cfg['buffer_length']} m is shorter than {need:.1f} m, twice the sensor "
            f"reach ({sensor_reach(cfg):.0f} m: max(view_distance, lidar.max_range)) plus margins: training "
            "frames would see val/test structure; leave it null (auto) or raise it"
        )
    return cfg


def _route_waypoints(x0: float, x1: float, B: float, rows: int) -> list[tuple[float, float]]:
    if rows == 1:
        return [(x0, 0.0), (x1, 0.0)]
    return [(x0, B), (x0, 2 * B), (x1, 2 * B), (x1, 0.0), (x0, 0.0), (x0, B), (x1, B)]


def smooth_route(waypoints: np.ndarray, step: float, corner_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Polyline (K, 2) -> smoothed points (N, 2) every ~``step`` metres and arc lengths (N,)."""
    seg = np.diff(waypoints, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    pts = [waypoints[:1]]
    for a, d, L in zip(waypoints[:-1], seg, lens):
        n = max(int(np.ceil(L / (step / 2))), 1)
        f = (np.arange(1, n + 1) / n)[:, None]
        pts.append(a[None] + f * d[None])
    dense = np.concatenate(pts)
    sig = corner_sigma / (step / 2)
    dense = np.stack([gaussian_filter1d(dense[:, k], sig, mode="nearest") for k in range(2)], axis=1)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    grid = np.arange(0.0, s[-1], step)
    xy = np.stack([np.interp(grid, s, dense[:, k]) for k in range(2)], axis=1)
    return xy, grid


def route_intervals(
    route_xy: np.ndarray, route_s: np.ndarray, regions: dict[str, tuple[float, float]]
) -> dict[str, tuple[float, float]]:
    """Route arc-length interval (s_min, s_max) of each region: the route samples within
    ``REGION_TOLERANCE`` of the region's x interval, which must be one contiguous stretch."""
    out = {}
    for name, (x0, x1) in regions.items():
        idx = np.flatnonzero((route_xy[:, 0] >= x0 - REGION_TOLERANCE) & (route_xy[:, 0] <= x1 + REGION_TOLERANCE))
        if len(idx) == 0 or idx[-1] - idx[0] + 1 != len(idx):
            raise AssertionError(f"region {name}: the route does not cover it in one stretch")
        out[name] = (float(route_s[idx[0]]), float(route_s[idx[-1]]))
    return out


def build_town(params: dict, seed: int) -> Town:
    """Generate the static town for resolved world ``params`` (see :func:`resolve_world_params`)."""
    rng = np.random.default_rng([seed, 7])
    B = float(params["block"])
    rows = int(params["rows"])
    rw = float(params.get("road_width", 8.0))
    sw = float(params.get("sidewalk_width", 2.0))
    half = rw / 2
    buf = float(params["buffer_length"])
    blocks = params["region_blocks"]
    y_entry = B if rows == 2 else 0.0
    n_types = int(params.get("building_types", 24))
    n_common = max(1, int(params.get("common_types", 4)))
    atlas = make_facade_atlas(n_types, rng)
    objs = TownObjects(rng, atlas, n_common, n_types, float(params.get("shared_type_fraction", 0.4)))

    regions: dict[str, tuple[float, float]] = {}
    route_wp: list[tuple[float, float]] = []
    roads: list[tuple[float, float, float, float]] = []
    nodes: list[tuple[float, float]] = []
    cells: list[tuple[float, float, float, float, str]] = []
    ycuts = [-B] + [j * B for j in range(rows + 1)] + [(rows + 1) * B]
    inset = half + sw
    x = 0.0
    for k, name in enumerate(REGION_ORDER):
        x0, x1 = x, x + blocks[name] * B
        regions[name] = (x0, x1)
        xs = [x0 + i * B for i in range(blocks[name] + 1)]
        for xv in xs:
            roads.append((xv, 0.0, xv, rows * B))
            nodes += [(xv, j * B) for j in range(rows + 1)]
        roads += [(x0, j * B, x1, j * B) for j in range(rows + 1)]
        for xv in xs[1:-1]:  # dead-end side streets off the outer edges
            if rng.random() < 0.45:
                roads.append((xv, -0.75 * B, xv, 0.0) if rng.random() < 0.5 else (xv, rows * B, xv, (rows + 0.75) * B))
        xc = [x0 - B] + xs + [x1 + B]  # the region's blocks and one ring of outer cells
        for xa, xb in zip(xc[:-1], xc[1:]):
            for ya, yb in zip(ycuts[:-1], ycuts[1:]):
                rect = (xa + inset, xb - inset, ya + inset, yb - inset)
                if rect[1] - rect[0] >= 4 and rect[3] - rect[2] >= 4:
                    cells.append((*rect, objs.cell(rect)))
        route_wp += _route_waypoints(x0, x1, B, rows)
        if k < len(REGION_ORDER) - 1:
            roads.append((x1, y_entry, x1 + buf, y_entry))  # the connecting road across the buffer
        x = x1 + buf
    roads_arr = np.array([(*r, rw) for r in roads], dtype=np.float64)
    route_xy, route_s = smooth_route(np.array(route_wp, dtype=np.float64), 0.1, CORNER_SIGMA)

    nodes_arr = np.array(nodes + [(r[0], r[1]) for r in roads] + [(r[2], r[3]) for r in roads])
    for road in roads_arr:
        objs.along_road(road, nodes_arr, half, sw)
    x_start, x_end = regions["train"][0], regions["test"][1]
    ground = paint_ground(
        rng,
        roads_arr,
        nodes,
        cells,
        (x_start - B - 10, x_end + B + 10),
        (-B - 10, (rows + 1) * B + 10),
        half,
        sw,
        float(params.get("ground_resolution", 0.1)),
    )
    return Town(
        boxes=make_table("boxes", objs.boxes),
        cylinders=make_table("cylinders", objs.cyls),
        ellipsoids=make_table("ellipsoids", objs.ells),
        foliage=np.array(objs.foliage, dtype=bool),
        atlas=atlas,
        ground=ground,
        roads=roads_arr,
        parking=np.array(objs.parking, dtype=np.float64).reshape(-1, 3),
        small_spots=np.array(objs.small, dtype=np.float64).reshape(-1, 2),
        sidewalk_paths=np.array(objs.walk, dtype=np.float64).reshape(-1, 4),
        route_xy=route_xy,
        route_s=route_s,
        regions=regions,
        region_s=route_intervals(route_xy, route_s, regions),
        params=dict(params, y_entry=y_entry),
    )
