"""Camera and LiDAR rendering by ray casting (numpy, vectorized over all rays of a sensor).

Shading: albedo from procedural textures, Lambert term from the surface normal and the sun
direction, hemispheric ambient light, distance haze, then the session's colour cast, brightness
and sensor noise. Images are RGB uint8 (H, W, 3); scans are float32 (N, 4) x, y, z, intensity in
the LiDAR frame (the caller moves them into the body frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from bevpr.data.synthetic.raycast import BOX, CYL, ELL, GROUND, NONE, cast_rays, tile_groups
from bevpr.data.synthetic.scene import LIDAR_REFLECTIVITY, Mat, Scene
from bevpr.data.synthetic.textures import (
    FOLIAGE_COLORS,
    GROUND_LIDAR,
    FacadeAtlas,
    GroundMap,
    ground_palette,
    hash01,
    sample_facade,
    value_noise2,
)

TILE_PX = 32  # image tiles (pixels) for which the scene is culled before ray casting


@dataclass
class Appearance:
    """Illumination and sensor of one session.

    Attributes:
        brightness: global gain. cast: (3,) RGB gain (colour cast). sun_azimuth_deg /
        sun_elevation_deg: light direction in the map frame. ambient / sun: light strengths.
        noise_sigma: sensor noise std in [0, 1] intensity units. fog_distance: haze e-folding
        distance, metres. sky_top / sky_horizon: (3,) sky colours. cloud: cloud opacity in [0, 1].
        ego_light: strength of light carried by the vehicle (headlights, night), falling off as
        1 / (1 + (d / ego_light_range)^2) with distance d (metres). season: summer | autumn | winter.
    """

    brightness: float = 1.0
    cast: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 45.0
    ambient: float = 0.45
    sun: float = 0.65
    noise_sigma: float = 0.01
    fog_distance: float = 120.0
    sky_top: tuple[float, float, float] = (0.35, 0.55, 0.85)
    sky_horizon: tuple[float, float, float] = (0.75, 0.82, 0.9)
    cloud: float = 0.6
    ego_light: float = 0.0
    ego_light_range: float = 12.0
    season: str = "summer"
    ground_pal: np.ndarray = field(init=False, repr=False)
    foliage_pal: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.ground_pal = ground_palette(self.season)
        self.foliage_pal = FOLIAGE_COLORS[self.season]

    @property
    def sun_dir(self) -> np.ndarray:
        """Unit vector towards the sun (3,), map frame."""
        az, el = np.deg2rad(self.sun_azimuth_deg), np.deg2rad(self.sun_elevation_deg)
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], dtype=np.float32)


@dataclass
class Textures:
    """Texture sources: the facade atlas, the ground raster and (per session, optional) a ground
    shadow raster on the ground raster's grid (True: the sun is occluded)."""

    atlas: FacadeAtlas
    ground: GroundMap
    shadow: np.ndarray | None = None

    def shadowed(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N,) bool: ground points (map frame, metres) in shadow."""
        if self.shadow is None:
            return np.zeros(len(x), dtype=bool)
        g = self.ground
        j = np.clip(np.floor((x - g.x0) / g.res).astype(np.int64), 0, self.shadow.shape[1] - 1)
        i = np.clip(np.floor((y - g.y0) / g.res).astype(np.int64), 0, self.shadow.shape[0] - 1)
        return self.shadow[i, j]


def _surface_samples(scene: Scene) -> list[np.ndarray]:
    """Per primitive, points (n, 3) on its surface whose ground shadows' convex hull is its shadow."""
    out = []
    b = scene.boxes
    for lo, hi in zip(b.lo, b.hi):
        out.append(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]))
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    c = scene.cylinders
    for cxy, r, z0, z1 in zip(c.cxy, c.r, c.z0, c.z1):
        p = cxy[None] + r * ring
        out.append(np.concatenate([np.c_[p, np.full(12, z0)], np.c_[p, np.full(12, z1)]]))
    e = scene.ellipsoids
    el = np.array([-0.6, 0.0, 0.6])
    sph = np.concatenate(
        [np.c_[np.cos(a) * ring, np.full(12, np.sin(a))] for a in el] + [np.array([[0, 0, 1], [0, 0, -1]])]
    )
    for cc, rr in zip(e.c, e.radii):
        out.append(cc[None] + sph * rr[None])
    return out


def shadow_raster(scene: Scene, sun_dir: np.ndarray, ground: GroundMap) -> np.ndarray:
    """Hard ground shadows (H, W) bool of every primitive for a sun direction (3,) (map frame),
    on the grid of ``ground``: each primitive's surface samples are projected along the sun ray onto
    z = 0 and the convex hull is filled (shadows on walls and roofs are not modelled)."""
    import cv2

    mask = np.zeros(ground.cls.shape, dtype=np.uint8)
    if sun_dir[2] <= 0.05:
        return mask.astype(bool)
    shift = sun_dir[:2] / sun_dir[2]
    for pts in _surface_samples(scene):
        q = pts[:, :2] - pts[:, 2:3] * shift[None]
        pix = np.stack([(q[:, 0] - ground.x0) / ground.res, (q[:, 1] - ground.y0) / ground.res], 1)
        hull = cv2.convexHull(np.round(pix).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Unit ray directions (H*W, 3) in the OpenCV camera frame through pixel centres (row-major)."""
    K = np.asarray(K, dtype=np.float64)
    return _pixel_rays(K.tobytes(), int(height), int(width))


@lru_cache(maxsize=16)
def _pixel_rays(K_bytes: bytes, height: int, width: int) -> np.ndarray:  # per camera, once per process
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    d = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    d.flags.writeable = False
    return d


def albedo(scene: Scene, tex: Textures, app: Appearance, hits) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (R, 3) and LiDAR reflectivity (R,) at the hits (sky rows stay 0)."""
    R = len(hits.t)
    col = np.zeros((R, 3), dtype=np.float32)
    refl = np.zeros(R, dtype=np.float32)
    p, n = hits.point, hits.normal
    m = hits.kind == GROUND
    if m.any():
        cls, noise = tex.ground.lookup(p[m, 0], p[m, 1])
        col[m] = app.ground_pal[cls] * (0.7 + 0.6 * noise)[:, None]
        refl[m] = GROUND_LIDAR[cls] * (0.8 + 0.4 * noise)
    m = hits.kind == BOX
    if m.any():
        b = scene.boxes
        j = hits.index[m]
        mat = b.mat[j]
        pm, nm = p[m], n[m]
        c = np.zeros((len(j), 3), dtype=np.float32)
        u = np.where(np.abs(nm[:, 0]) > 0.5, pm[:, 1], pm[:, 0])
        v = pm[:, 2] - b.lo[j, 2]
        fac = mat == Mat.FACADE
        roof = fac & (np.abs(nm[:, 2]) > 0.5)
        wall = fac & ~roof
        if wall.any():
            jj = j[wall]
            uu = u[wall] + b.param[jj, 0]
            dirt = 0.85 + 0.3 * value_noise2(uu, v[wall], 4.0, seed=3)
            c[wall] = sample_facade(tex.atlas, b.tex[jj].astype(np.int64), uu, v[wall]) * b.color0[jj] * dirt[:, None]
        if roof.any():
            c[roof] = b.color1[j[roof]] * (0.85 + 0.3 * value_noise2(pm[roof, 0], pm[roof, 1], 1.5, seed=4))[:, None]
        car = mat == Mat.CAR
        if car.any():
            low = v[car] < 0.22
            c[car] = b.color0[j[car]] * np.where(low, 0.25, 1.0)[:, None]
        glass = mat == Mat.GLASS
        if glass.any():
            c[glass] = b.color0[j[glass]] * (0.8 + 0.4 * np.clip(nm[glass, 2], 0, 1))[:, None]
        fence = mat == Mat.FENCE
        if fence.any():
            jf = j[fence]
            period = np.maximum(b.param[jf, 0], 0.05)
            slat = np.mod(u[fence] / period, 1.0) < 0.65
            rail = pm[fence, 2] > b.hi[jf, 2] - 0.12
            c[fence] = b.color0[jf] * np.where(slat | rail, 1.0, 0.45)[:, None]
        plain = (mat == Mat.PLAIN) | (mat == Mat.POLE) | (mat == Mat.TRUNK) | (mat == Mat.SKIN)
        if plain.any():
            c[plain] = (
                b.color0[j[plain]] * (0.9 + 0.2 * hash01(np.floor(u[plain] * 8), np.floor(v[plain] * 8)))[:, None]
            )
        col[m] = c
        refl[m] = LIDAR_REFLECTIVITY[mat]
    m = hits.kind == CYL
    if m.any():
        cy = scene.cylinders
        j = hits.index[m]
        mat = cy.mat[j]
        pm = p[m]
        ang = np.arctan2(pm[:, 1] - cy.cxy[j, 1], pm[:, 0] - cy.cxy[j, 0])
        rough = 0.8 + 0.4 * hash01(np.floor(ang * 4), np.floor(pm[:, 2] * 5), seed=5)
        c = cy.color0[j] * rough[:, None]
        upper = (mat == Mat.SKIN) & (pm[:, 2] > cy.z0[j] + 0.55 * (cy.z1[j] - cy.z0[j]))
        c[upper] = cy.color1[j[upper]]
        col[m] = c
        refl[m] = LIDAR_REFLECTIVITY[mat]
    m = hits.kind == ELL
    if m.any():
        e = scene.ellipsoids
        j = hits.index[m]
        mat = e.mat[j]
        pm = p[m]
        fol = mat == Mat.FOLIAGE
        c = e.color0[j].copy()
        if fol.any():
            q = np.floor(pm[fol] * 3.0)
            blot = 0.6 + 0.8 * hash01(q[:, 0], q[:, 1], q[:, 2], seed=6)
            c[fol] = app.foliage_pal[e.tex[j[fol]] % len(app.foliage_pal)] * e.param[j[fol], 0:1] * blot[:, None]
        col[m] = c
        refl[m] = LIDAR_REFLECTIVITY[mat]
    return col, refl


def sky_color(dirs: np.ndarray, app: Appearance) -> np.ndarray:
    """Sky colour (R, 3) of ray directions (R, 3): horizon-to-zenith gradient with soft clouds."""
    e = np.clip(dirs[:, 2] * 2.2, 0.0, 1.0)[:, None]
    top, hor = np.asarray(app.sky_top, np.float32), np.asarray(app.sky_horizon, np.float32)
    sky = hor * (1 - e) + top * e
    z = np.maximum(dirs[:, 2], 0.05)
    cloud = value_noise2(dirs[:, 0] / z, dirs[:, 1] / z, 0.6, seed=9)
    cloud = np.clip((cloud - 0.55) * 3.0, 0, 1)[:, None] * (dirs[:, 2:3] > 0) * np.float32(app.cloud)
    return sky * (1 - cloud) + 0.95 * cloud


def render_camera(
    scene: Scene,
    tex: Textures,
    app: Appearance,
    K: np.ndarray,
    T_map_cam: np.ndarray,
    image_hw: tuple[int, int],
    rng: np.random.Generator | None = None,
    max_distance: float = 90.0,
    gain: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one pinhole camera.

    Args:
        scene: primitives in the map frame (already culled or not).
        K: (3, 3) intrinsics. T_map_cam: (4, 4) camera (OpenCV) to map.
        image_hw: (H, W). rng: source of sensor noise (None: no noise). gain: per-frame exposure.

    Returns:
        rgb (H, W, 3) uint8 and depth (H, W) float32 ray length in metres (inf where sky).
    """
    H, W = image_hw
    R = T_map_cam[:3, :3].astype(np.float32)
    o = T_map_cam[:3, 3].astype(np.float32)
    dirs = pixel_rays(K, H, W) @ R.T
    sc = scene.near(o[:2], max_distance)
    hits = cast_rays(sc, o, dirs, max_t=max_distance, groups=tile_groups(H, W, TILE_PX, TILE_PX))
    col, _ = albedo(sc, tex, app, hits)
    sun = app.sun_dir
    lam = np.clip(hits.normal @ sun, 0.0, 1.0)
    g = hits.kind == GROUND
    if g.any() and tex.shadow is not None:
        lam[g] = np.where(tex.shadowed(hits.point[g, 0], hits.point[g, 1]), 0.0, lam[g])
    light = app.ambient * (0.75 + 0.25 * hits.normal[:, 2]) + app.sun * lam
    if app.ego_light > 0:  # light from the vehicle: facing surfaces, falling off with distance
        facing = np.abs(np.sum(hits.normal * dirs, axis=1))
        d = np.where(np.isfinite(hits.t), hits.t, np.float32(1e6)) / np.float32(app.ego_light_range)
        light = light + np.float32(app.ego_light) * facing / (1.0 + d * d)
    shaded = col * light[:, None]
    fog = np.exp(-np.where(np.isfinite(hits.t), hits.t, 0.0) / app.fog_distance)[:, None]
    hor = np.asarray(app.sky_horizon, np.float32)
    shaded = shaded * fog + hor * (1 - fog)
    sky = hits.kind == NONE
    out = shaded
    out[sky] = sky_color(dirs[sky], app)
    out = out * np.asarray(app.cast, np.float32) * (app.brightness * gain)
    if rng is not None and app.noise_sigma > 0:
        out = out + rng.normal(0.0, app.noise_sigma, out.shape).astype(np.float32)
    img = (np.clip(out, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(H, W, 3)
    return img, hits.t.reshape(H, W)


def lidar_directions(lidar_cfg: dict) -> np.ndarray:
    """Unit beam directions (beams * azimuths, 3) in the LiDAR frame (x fwd, y left, z up)."""
    beams = int(lidar_cfg.get("beams", 32))
    lo, hi = (float(v) for v in lidar_cfg.get("vfov_deg", [-25.0, 15.0]))
    res = float(lidar_cfg.get("azimuth_resolution_deg", 1.0))
    if beams < 1 or res <= 0 or hi < lo:
        raise ValueError(
            f"data.world.lidar: need beams >= 1, azimuth_resolution_deg > 0, vfov_deg [lo, hi]; "
            f"got beams={beams}, res={res}, vfov=[{lo}, {hi}]"
        )
    el = np.deg2rad(np.linspace(lo, hi, beams)) if beams > 1 else np.array([np.deg2rad(lo)])
    az = np.deg2rad(np.arange(0.0, 360.0, res))
    E, A = np.meshgrid(el, az, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    return d.astype(np.float32)


def render_lidar(
    scene: Scene,
    tex: Textures,
    app: Appearance,
    T_map_lidar: np.ndarray,
    lidar_cfg: dict,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Cast every beam; returns float32 (N, 4) x, y, z (LiDAR frame, metres) and intensity in [0, 1].

    Returns with range in [min_range, max_range] are kept; range noise N(0, range_noise) metres;
    intensity = material reflectivity * (0.4 + 0.6 |cos incidence|) plus noise.
    """
    max_range = float(lidar_cfg.get("max_range", 60.0))
    min_range = float(lidar_cfg.get("min_range", 1.0))
    sigma = float(lidar_cfg.get("range_noise", 0.02))
    d_l = lidar_directions(lidar_cfg)
    R = T_map_lidar[:3, :3].astype(np.float32)
    o = T_map_lidar[:3, 3].astype(np.float32)
    d_m = d_l @ R.T
    sc = scene.near(o[:2], max_range)
    beams = int(lidar_cfg.get("beams", 32))
    groups = tile_groups(beams, len(d_l) // beams, max(beams // 4, 1), max(len(d_l) // beams // 18, 1))
    hits = cast_rays(sc, o, d_m, max_t=max_range, groups=groups)
    _, refl = albedo(sc, tex, app, hits)
    r = hits.t
    keep = np.isfinite(r) & (r >= min_range)
    r = r[keep]
    if rng is not None and sigma > 0:
        r = r + rng.normal(0.0, sigma, r.shape).astype(np.float32)
    cosi = np.abs(np.sum(hits.normal[keep] * d_m[keep], axis=1))
    inten = refl[keep] * (0.4 + 0.6 * cosi)
    if rng is not None:
        inten = inten + rng.normal(0.0, 0.02, inten.shape).astype(np.float32)
    pts = d_l[keep] * r[:, None]
    return np.concatenate([pts, np.clip(inten, 0, 1)[:, None]], axis=1).astype(np.float32)
