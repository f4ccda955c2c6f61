"""Procedural textures: integer hash noise, facade tile atlas, ground albedo raster.

All functions are deterministic functions of their integer inputs and seeds (no global RNG), so a
texel looks the same in every worker process and every run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TILE = 32  # texels per facade tile side

# Ground classes (uint8 raster values).
G_GRASS, G_ROAD, G_LANE, G_SIDEWALK, G_PATCH, G_CROSSWALK, G_DIRT, G_PARKING = range(8)
GROUND_LIDAR = np.array([0.2, 0.12, 0.7, 0.3, 0.1, 0.7, 0.2, 0.14], dtype=np.float32)


def hash_u32(*coords: np.ndarray, seed: int = 0) -> np.ndarray:
    """Avalanche hash of integer coordinate arrays (broadcast) -> uint32 array."""
    h = np.full(np.broadcast(*coords).shape, (seed * 0x9E3779B1 + 0x85EBCA6B) & 0xFFFFFFFF, dtype=np.uint32)
    primes = (0x27D4EB2D, 0x165667B1, 0xC2B2AE3D, 0x9E3779B1)
    for k, c in enumerate(coords):
        c = np.asarray(c).astype(np.int64).astype(np.uint32)
        h ^= c * np.uint32(primes[k % 4])
        h = (h << np.uint32(13)) | (h >> np.uint32(19))
        h *= np.uint32(0x85EBCA6B)
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def hash01(*coords: np.ndarray, seed: int = 0) -> np.ndarray:
    """Hash noise in [0, 1) (float32) of integer coordinates."""
    return (hash_u32(*coords, seed=seed) >> np.uint32(8)).astype(np.float32) / np.float32(1 << 24)


def value_noise2(x: np.ndarray, y: np.ndarray, scale: float, seed: int = 0) -> np.ndarray:
    """Smooth 2D value noise in [0, 1) at float coordinates (metres), lattice spacing ``scale``."""
    x = np.asarray(x, dtype=np.float32) / scale
    y = np.asarray(y, dtype=np.float32) / scale
    ix, iy = np.floor(x), np.floor(y)
    fx, fy = x - ix, y - iy
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix, iy = ix.astype(np.int64), iy.astype(np.int64)
    v00 = hash01(ix, iy, seed=seed)
    v10 = hash01(ix + 1, iy, seed=seed)
    v01 = hash01(ix, iy + 1, seed=seed)
    v11 = hash01(ix + 1, iy + 1, seed=seed)
    return (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy


# --------------------------------------------------------------------------------------------- facades
WALL_PALETTE = np.array(
    [
        [0.72, 0.36, 0.28], [0.80, 0.74, 0.62], [0.55, 0.55, 0.58], [0.86, 0.84, 0.80], [0.45, 0.30, 0.24],
        [0.62, 0.70, 0.74], [0.90, 0.80, 0.55], [0.40, 0.45, 0.40], [0.75, 0.55, 0.45], [0.30, 0.32, 0.38],
        [0.85, 0.60, 0.40], [0.60, 0.50, 0.65],
    ],
    dtype=np.float32,
)  # fmt: skip
GLASS_PALETTE = np.array([[0.15, 0.2, 0.28], [0.25, 0.32, 0.35], [0.1, 0.12, 0.15], [0.35, 0.42, 0.5]], np.float32)
FRAME_PALETTE = np.array([[0.92, 0.92, 0.9], [0.2, 0.2, 0.2], [0.5, 0.35, 0.2], [0.7, 0.7, 0.72]], np.float32)
ROOF_PALETTE = np.array([[0.35, 0.33, 0.32], [0.5, 0.25, 0.2], [0.25, 0.27, 0.3], [0.55, 0.55, 0.5]], np.float32)


@dataclass
class FacadeAtlas:
    """Facade tiles: ``tiles`` (T, 2, TILE, TILE, 3) float32 RGB albedo (index 1: ground-floor
    variant), ``period`` (T, 2) metres per tile (horizontal, vertical). Row 0 of a tile is its bottom."""

    tiles: np.ndarray
    period: np.ndarray


def make_facade_atlas(num_types: int, rng: np.random.Generator) -> FacadeAtlas:
    """Generate ``num_types`` facade styles (wall pattern, window layout, colours)."""
    tiles = np.zeros((num_types, 2, TILE, TILE, 3), dtype=np.float32)
    period = np.zeros((num_types, 2), dtype=np.float32)
    yy, xx = np.meshgrid(np.arange(TILE), np.arange(TILE), indexing="ij")
    for t in range(num_types):
        wall = WALL_PALETTE[rng.integers(len(WALL_PALETTE))] * rng.uniform(0.85, 1.1)
        glass = GLASS_PALETTE[rng.integers(len(GLASS_PALETTE))]
        frame = FRAME_PALETTE[rng.integers(len(FRAME_PALETTE))]
        pattern = rng.integers(4)  # 0 brick, 1 plaster, 2 panels, 3 siding
        period[t] = (rng.uniform(2.2, 4.5), rng.uniform(2.8, 3.6))
        base = np.broadcast_to(wall, (TILE, TILE, 3)).copy()
        n = hash01(xx, yy, seed=1000 + t)[..., None]
        if pattern == 0:
            row = yy // 3
            mortar = (yy % 3 == 0) | (((xx + (row % 2) * 3) % 6) == 0)
            base *= 0.85 + 0.3 * hash01(xx // 6, row, seed=t)[..., None]
            base[mortar] = 0.8 * np.array([0.85, 0.82, 0.78])
        elif pattern == 1:
            base *= 0.9 + 0.2 * n
        elif pattern == 2:
            seam = (xx % 16 == 0) | (yy % 16 == 0)
            base[seam] *= 0.6
        else:
            base *= np.where((yy % 4) == 0, 0.7, 1.0)[..., None]
        base *= 0.95 + 0.1 * n
        ground = base.copy()
        # upper floors: one or two windows per bay
        nwin = int(rng.integers(1, 3))
        ww = rng.uniform(0.35, 0.8) / nwin
        wy0, wy1 = rng.uniform(0.25, 0.4), rng.uniform(0.75, 0.9)
        mullion = bool(rng.integers(2))
        sill = bool(rng.integers(2))
        top = base.copy()
        for k in range(nwin):
            cxw = (k + 0.5) / nwin
            x0, x1 = int((cxw - ww / 2) * TILE), int((cxw + ww / 2) * TILE)
            y0, y1 = int(wy0 * TILE), int(wy1 * TILE)
            top[y0 - 1 : y1 + 1, x0 - 1 : x1 + 1] = frame
            g = glass * (0.8 + 0.5 * (yy[y0:y1, x0:x1, None] - y0) / max(y1 - y0, 1))
            top[y0:y1, x0:x1] = g
            if mullion:
                top[y0:y1, (x0 + x1) // 2] = frame
            if sill:
                top[y0 - 2 : y0 - 1, x0 - 2 : x1 + 2] = frame * 0.8
        if rng.random() < 0.3:  # cornice between floors
            top[TILE - 2 :] *= 0.7
        # ground floor: shop window, door, or the same as above
        style = rng.integers(3)
        if style == 0:
            ground[3:24, 2:30] = frame
            ground[4:23, 3:29] = glass * 1.2
            ground[24:28] = FRAME_PALETTE[rng.integers(len(FRAME_PALETTE))] * 0.9  # awning / sign band
        elif style == 1:
            ground[0:24, 11:21] = frame * 0.6
            ground[1:23, 12:20] = np.array([0.35, 0.22, 0.12]) * rng.uniform(0.7, 1.3)
        else:
            ground = top.copy()
        tiles[t, 0] = np.clip(top, 0, 1)
        tiles[t, 1] = np.clip(ground, 0, 1)
    return FacadeAtlas(tiles=tiles, period=period)


def sample_facade(atlas: FacadeAtlas, tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) of facade type ``tex`` (N,) at horizontal ``u`` and height ``v`` (N,) metres."""
    per = atlas.period[tex]
    iu = (np.floor(u / per[:, 0] * TILE).astype(np.int64)) % TILE
    fv = v / per[:, 1]
    iv = (np.floor(fv * TILE).astype(np.int64)) % TILE
    floor0 = (fv < 1.0).astype(np.int64)
    return atlas.tiles[tex, floor0, iv, iu]


# --------------------------------------------------------------------------------------------- ground
@dataclass
class GroundMap:
    """Ground classes and noise on a raster: ``cls`` (H, W) uint8 and ``noise`` (H, W) uint8; texel
    (i, j) covers x in x0 + [j, j+1) * res, y in y0 + [i, i+1) * res (metres, map frame)."""

    cls: np.ndarray
    noise: np.ndarray
    x0: float
    y0: float
    res: float

    def lookup(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(class uint8 (N,), noise float32 in [0, 1) (N,)) at map points; outside the raster: grass."""
        j = np.floor((x - self.x0) / self.res).astype(np.int64)
        i = np.floor((y - self.y0) / self.res).astype(np.int64)
        H, W = self.cls.shape
        inside = (i >= 0) & (i < H) & (j >= 0) & (j < W)
        ic, jc = np.clip(i, 0, H - 1), np.clip(j, 0, W - 1)
        cls = np.where(inside, self.cls[ic, jc], G_GRASS).astype(np.uint8)
        noise = self.noise[ic, jc].astype(np.float32) / 255.0
        return cls, noise


def ground_palette(season: str) -> np.ndarray:
    """Albedo (8, 3) per ground class for a season (``summer``, ``autumn``, ``winter``)."""
    pal = np.array(
        [
            [0.30, 0.50, 0.22],  # grass
            [0.30, 0.30, 0.32],  # road
            [0.90, 0.90, 0.85],  # lane marking
            [0.62, 0.60, 0.57],  # sidewalk
            [0.20, 0.20, 0.22],  # asphalt patch
            [0.92, 0.92, 0.92],  # crosswalk
            [0.45, 0.36, 0.26],  # dirt
            [0.36, 0.35, 0.36],  # parking lane
        ],
        dtype=np.float32,
    )
    if season == "autumn":
        pal[G_GRASS] = [0.48, 0.45, 0.22]
        pal[G_DIRT] = [0.50, 0.34, 0.20]
    elif season == "winter":
        pal[G_GRASS] = [0.78, 0.80, 0.82]
        pal[G_DIRT] = [0.62, 0.60, 0.58]
        pal[G_SIDEWALK] = [0.70, 0.70, 0.72]
    elif season != "summer":
        raise ValueError(f"season must be summer, autumn or winter, got '{season}'")
    return pal


FOLIAGE_COLORS = {
    "summer": np.array([[0.20, 0.42, 0.15], [0.28, 0.50, 0.18], [0.16, 0.34, 0.14]], np.float32),
    "autumn": np.array([[0.70, 0.45, 0.12], [0.60, 0.30, 0.10], [0.55, 0.55, 0.15]], np.float32),
    "winter": np.array([[0.35, 0.30, 0.26], [0.40, 0.36, 0.32], [0.30, 0.27, 0.25]], np.float32),
}
FOLIAGE_SCALE = {"summer": 1.0, "autumn": 0.9, "winter": 0.55}
