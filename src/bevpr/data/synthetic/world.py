"""The procedural town: road network, regions, static objects, route, ground raster.

Layout (map frame, metres, z up). Regions ``train``, ``val`` and ``test`` are laid out along +x,
each a grid of ``region_blocks[name]`` x ``rows`` city blocks of side ``block``; between two regions
a ``buffer_length`` gap crossed by connecting roads (the buffer). Roads run along every block edge
(loops) and dead-end side streets branch off the outer edges. The route (driven by every session)
enters each region from the west, loops around its perimeter, crosses it along the middle road
(``rows = 2``; along y = 0 for ``rows = 1``) and leaves east through the buffer. A frame's region is
the region whose x interval contains it, otherwise ``buffer``; so frames of different regions are at
least ``buffer_length`` apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from bevpr.data.synthetic.scene import Mat, Table, make_table
from bevpr.data.synthetic.textures import (
    G_CROSSWALK,
    G_DIRT,
    G_GRASS,
    G_LANE,
    G_PARKING,
    G_PATCH,
    G_ROAD,
    G_SIDEWALK,
    ROOF_PALETTE,
    FacadeAtlas,
    GroundMap,
    hash01,
    make_facade_atlas,
    value_noise2,
)

REGION_ORDER = ("train", "val", "test")

# Knobs that a size preset fills when the config leaves them null (see conf/data/synthetic.yaml).
SIZE_PRESETS: dict[str, dict] = {
    "default": {
        "block": 22.0,
        "rows": 2,
        "region_blocks": {"train": 3, "val": 1, "test": 1},
        "buffer_length": 30.0,
        "frame_spacing": 1.0,
        "lidar_azimuth_resolution_deg": 1.0,
    },
    "tiny": {
        "block": 18.0,
        "rows": 1,
        "region_blocks": {"train": 2, "val": 1, "test": 1},
        "buffer_length": 20.0,
        "frame_spacing": 2.0,
        "lidar_azimuth_resolution_deg": 2.0,
    },
}


@dataclass
class Town:
    """Static world. ``route_xy`` (N, 2) is the smoothed route sampled every ``route_step`` metres,
    ``route_s`` (N,) its arc length. ``regions``: name -> (x_min, x_max) metres. ``roads``: (S, 5)
    rows x0, y0, x1, y1, width of axis-aligned road segments. ``parking`` (P, 3): x, y, axis (0 road
    along x, 1 along y). ``small_spots`` (Q, 2): sidewalk spots for bins / crates. ``canopy`` (E,)
    bool marks ellipsoids that are tree canopies or bushes (seasonal foliage)."""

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
    params: dict = field(default_factory=dict)

    def region_of(self, xy: np.ndarray) -> np.ndarray:
        """Region name per point (N, 2) -> (N,) str array (``buffer`` outside every region)."""
        out = np.full(len(xy), "buffer", dtype=object)
        for name, (a, b) in self.regions.items():
            out[(xy[:, 0] >= a) & (xy[:, 0] <= b)] = name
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

    # ---- regions and roads
    regions: dict[str, tuple[float, float]] = {}
    x = 0.0
    xcuts: list[float] = []
    route_wp: list[tuple[float, float]] = []
    roads: list[tuple[float, float, float, float]] = []
    nodes: list[tuple[float, float]] = []
    for k, name in enumerate(REGION_ORDER):
        x0, x1 = x, x + blocks[name] * B
        regions[name] = (x0, x1)
        xs = [x0 + i * B for i in range(blocks[name] + 1)]
        xcuts += xs
        for xv in xs:
            roads.append((xv, 0.0, xv, rows * B))
            for j in range(rows + 1):
                nodes.append((xv, j * B))
        route_wp += _route_waypoints(x0, x1, B, rows)
        x = x1 + (buf if k < len(REGION_ORDER) - 1 else 0.0)
    x_start, x_end = regions["train"][0], regions["test"][1]
    for j in range(rows + 1):  # horizontal roads run through regions and buffers: loops everywhere
        roads.append((x_start, j * B, x_end, j * B))
    # dead-end side streets (branches) off the outer edges
    for xv in xcuts[1:-1]:
        if rng.random() < 0.45:
            if rng.random() < 0.5:
                roads.append((xv, -0.75 * B, xv, 0.0))
            else:
                roads.append((xv, rows * B, xv, (rows + 0.75) * B))
    roads_arr = np.array([(*r, rw) for r in roads], dtype=np.float64)
    route_step = 0.1
    route_xy, route_s = smooth_route(np.array(route_wp, dtype=np.float64), route_step, 2.0)

    # ---- facade atlas and building types
    n_types = int(params.get("building_types", 24))
    n_common = max(1, int(params.get("common_types", 4)))
    shared = float(params.get("shared_type_fraction", 0.4))
    atlas = make_facade_atlas(n_types, rng)

    boxes: list[dict] = []
    cyls: list[dict] = []
    ells: list[dict] = []
    foliage: list[bool] = []

    def add_tree(px: float, py: float, scale: float = 1.0) -> None:
        h = rng.uniform(3.0, 5.5) * scale
        rr = rng.uniform(1.4, 2.6) * scale
        rz = rng.uniform(1.2, 2.2) * scale
        cz = max(h, 2.7 + rz)
        cyls.append(
            {
                "cxy": (px, py),
                "r": rng.uniform(0.12, 0.25),
                "z0": 0.0,
                "z1": cz,
                "mat": Mat.TRUNK,
                "color0": (0.35, 0.25, 0.17),
            }
        )
        ells.append(
            {
                "c": (px, py, cz),
                "radii": (rr, rr, rz),
                "mat": Mat.FOLIAGE,
                "tex": int(rng.integers(3)),
                "param": (rng.uniform(0.8, 1.2), 0, 0, 0),
            }
        )
        foliage.append(True)

    def add_bush(px: float, py: float) -> None:
        r = rng.uniform(0.5, 1.2)
        ells.append(
            {
                "c": (px, py, 0.3 * r),
                "radii": (r, r * rng.uniform(0.8, 1.3), 0.8 * r),
                "mat": Mat.FOLIAGE,
                "tex": int(rng.integers(3)),
                "param": (rng.uniform(0.7, 1.0), 0, 0, 0),
            }
        )
        foliage.append(True)

    def add_fence(ax: float, ay: float, bx: float, by: float) -> None:
        h = rng.uniform(0.9, 1.8)
        t = 0.06
        lo = (min(ax, bx) - t, min(ay, by) - t, 0.0)
        hi = (max(ax, bx) + t, max(ay, by) + t, h)
        col = [(0.55, 0.4, 0.25), (0.3, 0.3, 0.32), (0.85, 0.85, 0.82)][int(rng.integers(3))]
        boxes.append({"lo": lo, "hi": hi, "mat": Mat.FENCE, "color0": col, "param": (rng.uniform(0.12, 0.3), 0, 0, 0)})

    # ---- cells between roads
    ycuts = [-B] + [j * B for j in range(rows + 1)] + [(rows + 1) * B]
    xc = sorted(set([x_start - B] + xcuts + [x_end + B]))
    inset = half + sw
    cls_cells: list[tuple[float, float, float, float, str]] = []
    for xa, xb in zip(xc[:-1], xc[1:]):
        for ya, yb in zip(ycuts[:-1], ycuts[1:]):
            ax0, ax1, ay0, ay1 = xa + inset, xb - inset, ya + inset, yb - inset
            if ax1 - ax0 < 4 or ay1 - ay0 < 4:
                continue
            u = rng.random()
            kind = "buildings" if u < 0.72 else ("park" if u < 0.9 else "lot")
            cls_cells.append((ax0, ax1, ay0, ay1, kind))
            if kind == "buildings":
                _fill_buildings(rng, boxes, (ax0, ax1, ay0, ay1), atlas, n_common, n_types, shared, add_bush)
            elif kind == "park":
                area = (ax1 - ax0) * (ay1 - ay0)
                for _ in range(int(area / 60) + 1):
                    add_tree(rng.uniform(ax0 + 1, ax1 - 1), rng.uniform(ay0 + 1, ay1 - 1), rng.uniform(0.9, 1.4))
                for _ in range(int(area / 40) + 1):
                    add_bush(rng.uniform(ax0 + 1, ax1 - 1), rng.uniform(ay0 + 1, ay1 - 1))
                if rng.random() < 0.6:
                    add_fence(ax0, ay0, ax1, ay0)
                    add_fence(ax0, ay1, ax1, ay1)
            else:  # fenced dirt lot with a shed
                add_fence(ax0, ay0, ax1, ay0)
                add_fence(ax0, ay1, ax1, ay1)
                add_fence(ax0, ay0, ax0, ay1)
                add_fence(ax1, ay0, ax1, ay1)
                w, d = rng.uniform(3, 6), rng.uniform(3, 5)
                cx, cy = rng.uniform(ax0 + w / 2 + 0.5, max(ax1 - w / 2 - 0.5, ax0 + w / 2 + 0.6)), (ay0 + ay1) / 2
                boxes.append(
                    {
                        "lo": (cx - w / 2, cy - d / 2, 0),
                        "hi": (cx + w / 2, cy + d / 2, rng.uniform(2.5, 3.5)),
                        "mat": Mat.FACADE,
                        "tex": int(rng.integers(n_types)),
                        "color0": (1, 1, 1),
                        "color1": ROOF_PALETTE[int(rng.integers(len(ROOF_PALETTE)))],
                    }
                )

    # ---- street furniture along roads: trees, poles; spots for parked cars and small objects
    parking: list[tuple[float, float, int]] = []
    small: list[tuple[float, float]] = []
    walk: list[tuple[float, float, float, float]] = []
    nodes_arr = np.array(nodes + [(r[0], r[1]) for r in roads] + [(r[2], r[3]) for r in roads])
    for x0, y0, x1, y1, _w in roads_arr:
        axis = 0 if abs(y1 - y0) < 1e-6 else 1
        L = abs(x1 - x0) + abs(y1 - y0)
        d = np.array([x1 - x0, y1 - y0]) / max(L, 1e-9)
        nrm = np.array([-d[1], d[0]])
        start = np.array([x0, y0])
        for side in (-1.0, 1.0):
            walk.append((*(start + side * (half + sw / 2) * nrm), *(start + d * L + side * (half + sw / 2) * nrm)))
            s = rng.uniform(3, 8)
            while s < L - 3:
                p = start + d * s
                if np.min(np.linalg.norm(nodes_arr - p[None], axis=1)) > half + 4.5:
                    parking.append((*(p + side * (half - 0.8) * nrm), axis))
                s += 6.0
            s = rng.uniform(2, 10)
            while s < L - 2:
                p = start + d * s
                clear = np.min(np.linalg.norm(nodes_arr - p[None], axis=1)) > half + sw + 0.5
                if clear:
                    q = p + side * (half + sw * 0.55) * nrm
                    u = rng.random()
                    if u < 0.35:
                        add_tree(*q)
                    elif u < 0.55:
                        h = rng.uniform(5.0, 7.5)
                        cyls.append(
                            {
                                "cxy": tuple(q),
                                "r": 0.09,
                                "z0": 0.0,
                                "z1": h,
                                "mat": Mat.POLE,
                                "color0": (0.45, 0.46, 0.48),
                            }
                        )
                        arm = q - side * 1.2 * nrm
                        lo = np.minimum(q, arm) - 0.12
                        hi = np.maximum(q, arm) + 0.12
                        boxes.append(
                            {"lo": (*lo, h - 0.25), "hi": (*hi, h), "mat": Mat.PLAIN, "color0": (0.35, 0.35, 0.37)}
                        )
                    elif u < 0.75:
                        small.append(tuple(p + side * (half + 0.6) * nrm))
                s += rng.uniform(6, 14)

    ground = _paint_ground(
        rng,
        roads_arr,
        nodes,
        cls_cells,
        (x_start - B - 10, x_end + B + 10),
        (-B - 10, (rows + 1) * B + 10),
        half,
        sw,
        float(params.get("ground_resolution", 0.1)),
    )
    ell_table = make_table("ellipsoids", ells)
    return Town(
        boxes=make_table("boxes", boxes),
        cylinders=make_table("cylinders", cyls),
        ellipsoids=ell_table,
        foliage=np.array(foliage, dtype=bool),
        atlas=atlas,
        ground=ground,
        roads=roads_arr,
        parking=np.array(parking, dtype=np.float64).reshape(-1, 3),
        small_spots=np.array(small, dtype=np.float64).reshape(-1, 2),
        sidewalk_paths=np.array(walk, dtype=np.float64).reshape(-1, 4),
        route_xy=route_xy,
        route_s=route_s,
        regions=regions,
        params=dict(params, y_entry=y_entry),
    )


def _fill_buildings(rng, boxes, rect, atlas, n_common, n_types, shared, add_bush) -> None:
    """Fill a cell with buildings along its longer side (varied widths, heights, setbacks, types)."""
    ax0, ax1, ay0, ay1 = rect
    along_x = (ax1 - ax0) >= (ay1 - ay0)
    a0, a1 = (ax0, ax1) if along_x else (ay0, ay1)
    b0, b1 = (ay0, ay1) if along_x else (ax0, ax1)
    depth = b1 - b0
    # one row (shallow cells) or two back-to-back rows facing opposite roads
    rows_b = [(b0, b1)] if depth < 18 else [(b0, (b0 + b1) / 2 - 0.5), ((b0 + b1) / 2 + 0.5, b1)]
    for rb0, rb1 in rows_b:
        a = a0
        while a < a1 - 3:
            w = min(rng.uniform(5, 14), a1 - a)
            if a1 - (a + w) < 3:
                w = a1 - a
            if rng.random() < 0.1:  # gap with a bush
                add_bush(*((a + w / 2, (rb0 + rb1) / 2) if along_x else ((rb0 + rb1) / 2, a + w / 2)))
                a += w
                continue
            t = int(rng.integers(n_common)) if rng.random() < shared else int(rng.integers(n_common, n_types))
            floors = int(rng.integers(1, 7))
            h = floors * float(atlas.period[t, 1]) + rng.uniform(0.2, 0.8)
            sb0 = rng.uniform(0, 1.5)
            sb1 = rng.uniform(0, 1.5)
            lo_a, hi_a = a + 0.2 * rng.random(), a + w - 0.2 * rng.random()
            lo_b, hi_b = rb0 + sb0, rb1 - sb1
            if hi_b - lo_b < 3:
                lo_b, hi_b = rb0, rb1
            lo = (lo_a, lo_b, 0.0) if along_x else (lo_b, lo_a, 0.0)
            hi = (hi_a, hi_b, h) if along_x else (hi_b, hi_a, h)
            tint = (1.0, 1.0, 1.0) if t < n_common else tuple(rng.uniform(0.85, 1.15, 3))
            boxes.append(
                {
                    "lo": lo,
                    "hi": hi,
                    "mat": Mat.FACADE,
                    "tex": t,
                    "color0": tint,
                    "color1": ROOF_PALETTE[int(rng.integers(len(ROOF_PALETTE)))],
                    "param": (rng.uniform(0, 10), 0, 0, 0),
                }
            )
            a += w


def _paint_ground(rng, roads, nodes, cells, xr, yr, half, sw, res) -> GroundMap:
    """Rasterize ground classes (grass, sidewalks, roads, markings, patches, crosswalks, dirt lots)."""
    W = int(np.ceil((xr[1] - xr[0]) / res))
    H = int(np.ceil((yr[1] - yr[0]) / res))
    cls = np.full((H, W), G_GRASS, dtype=np.uint8)

    def ij(x, y):
        return int(np.clip((y - yr[0]) / res, 0, H)), int(np.clip((x - xr[0]) / res, 0, W))

    def fill(xa, xb, ya, yb, value):
        i0, j0 = ij(min(xa, xb), min(ya, yb))
        i1, j1 = ij(max(xa, xb), max(ya, yb))
        cls[i0:i1, j0:j1] = value

    for ax0, ax1, ay0, ay1, kind in cells:
        if kind == "lot":
            fill(ax0, ax1, ay0, ay1, G_DIRT)
        elif kind == "park":
            for _ in range(3):
                cx, cy, r = rng.uniform(ax0, ax1), rng.uniform(ay0, ay1), rng.uniform(1, 3)
                fill(cx - r, cx + r, cy - r / 2, cy + r / 2, G_DIRT)
    for x0, y0, x1, y1, _w in roads:  # sidewalks under everything road-like
        fill(x0 - half - sw, x1 + half + sw, y0 - half - sw, y1 + half + sw, G_SIDEWALK)
    for x0, y0, x1, y1, _w in roads:
        fill(x0 - half, x1 + half, y0 - half, y1 + half, G_ROAD)
    for x0, y0, x1, y1, _w in roads:
        horiz = abs(y1 - y0) < 1e-6
        for side in (-1, 1):  # parking lanes
            if horiz:
                fill(x0 + half, x1 - half, y0 + side * (half - 1.8), y0 + side * half, G_PARKING)
            else:
                fill(x0 + side * (half - 1.8), x0 + side * half, y0 + half, y1 - half, G_PARKING)
        L = abs(x1 - x0) + abs(y1 - y0)
        s = half + 1.0
        while s < L - half - 1.0:  # dashed centre line
            e = min(s + 3.0, L - half - 1.0)
            if horiz:
                fill(x0 + s, x0 + e, y0 - 0.08, y0 + 0.08, G_LANE)
            else:
                fill(x0 - 0.08, x0 + 0.08, y0 + s, y0 + e, G_LANE)
            s += 6.0
        for _ in range(int(L / 12)):  # asphalt patches
            s = rng.uniform(0, L)
            w, d = rng.uniform(0.5, 3.0), rng.uniform(0.4, 2.0)
            off = rng.uniform(-half + 0.3, half - 0.3)
            if horiz:
                fill(x0 + s, x0 + s + w, y0 + off, y0 + off + d, G_PATCH)
            else:
                fill(x0 + off, x0 + off + d, y0 + s, y0 + s + w, G_PATCH)
    for nx, ny in nodes:  # zebra crossings on some intersections
        if rng.random() < 0.4:
            for k in range(-3, 4):
                o = k * 1.0
                fill(nx + half + 0.5, nx + half + 3.0, ny + o - 0.25, ny + o + 0.25, G_CROSSWALK)
                fill(nx + o - 0.25, nx + o + 0.25, ny + half + 0.5, ny + half + 3.0, G_CROSSWALK)
    seed = int(rng.integers(1 << 30))
    f = 4  # smooth noise on a 4x coarser grid, upsampled bilinearly; texel hash at full resolution
    jc, ic = np.meshgrid(np.arange(W // f + 2), np.arange(H // f + 2))
    xc, yc = xr[0] + jc * f * res, yr[0] + ic * f * res
    smooth = 0.55 * value_noise2(xc, yc, 3.0, seed) + 0.25 * value_noise2(xc, yc, 0.7, seed + 1)
    smooth = cv2.resize(
        smooth.astype(np.float32), (f * smooth.shape[1], f * smooth.shape[0]), interpolation=cv2.INTER_LINEAR
    )[:H, :W]
    jj, ii = np.meshgrid(np.arange(W, dtype=np.int32), np.arange(H, dtype=np.int32))
    noise = smooth + 0.2 * hash01(jj, ii, seed=seed)
    return GroundMap(cls=cls, noise=(noise * 255).astype(np.uint8), x0=xr[0], y0=yr[0], res=res)
