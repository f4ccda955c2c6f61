"""Ground raster of the town: road, parking lanes, markings, patches, crosswalks, sidewalks, grass, dirt."""

from __future__ import annotations

import cv2
import numpy as np

from bevpr.data.synthetic.textures import (
    G_CROSSWALK,
    G_DIRT,
    G_GRASS,
    G_LANE,
    G_PARKING,
    G_PATCH,
    G_ROAD,
    G_SIDEWALK,
    GroundMap,
    hash01,
    value_noise2,
)


def paint_ground(rng, roads, nodes, cells, xr, yr, half, sw, res) -> GroundMap:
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
