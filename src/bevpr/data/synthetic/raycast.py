"""Vectorized analytic ray intersection with a :class:`~bevpr.data.synthetic.scene.Scene` (numpy, float32).

Rays that share one origin (a camera centre or the LiDAR centre) are intersected against all
primitives at once: arrays of shape (rays, primitives) are built in chunks of primitives, so there
is no Python loop over rays or pixels. Groups of rays (image tiles) are first culled to the
primitives they can reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevpr.data.synthetic.scene import Scene

INF = np.float32(np.inf)
T_EPS = 1e-3  # metres: hits closer than this to the origin are ignored
CHUNK = 48  # primitives per vectorized block


@dataclass
class Hits:
    """Nearest intersections of R rays.

    Attributes:
        t: (R,) ray parameter = distance in metres for unit directions (inf: no hit).
        kind: (R,) int8, 0 none (sky), 1 ground, 2 box, 3 cylinder, 4 ellipsoid.
        index: (R,) int32 row in that kind's table (-1 for none/ground).
        normal: (R, 3) outward unit surface normal in the map frame.
        point: (R, 3) hit point in the map frame.
    """

    t: np.ndarray
    kind: np.ndarray
    index: np.ndarray
    normal: np.ndarray
    point: np.ndarray


NONE, GROUND, BOX, CYL, ELL = 0, 1, 2, 3, 4


def _safe_inverse(d: np.ndarray) -> np.ndarray:
    d = np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)
    return (1.0 / d).astype(np.float32)


def intersect_boxes(
    origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Slab test of rays from one ``origin`` (3,) along ``dirs`` (R, 3) against boxes ``lo``/``hi`` (M, 3).

    Returns (t (R,), index (R,) int32, -1 where no box is hit); origins inside a box see through it.
    """
    R = len(dirs)
    best_t = np.full(R, INF, dtype=np.float32)
    best_i = np.full(R, -1, dtype=np.int32)
    if len(lo) == 0 or R == 0:
        return best_t, best_i
    inv = _safe_inverse(dirs)
    lo = (lo - origin[None]).astype(np.float32)
    hi = (hi - origin[None]).astype(np.float32)
    rows = np.arange(R)
    for s in range(0, len(lo), CHUNK):
        tnear = None
        tfar = None
        for a in range(3):
            t0 = inv[:, a : a + 1] * lo[None, s : s + CHUNK, a]
            t1 = inv[:, a : a + 1] * hi[None, s : s + CHUNK, a]
            mn = np.minimum(t0, t1)
            mx = np.maximum(t0, t1, out=t1)
            tnear = mn if tnear is None else np.maximum(tnear, mn, out=tnear)
            tfar = mx if tfar is None else np.minimum(tfar, mx, out=tfar)
        miss = (tnear > tfar) | (tnear < T_EPS)
        tnear[miss] = INF
        j = np.argmin(tnear, axis=1)
        tj = tnear[rows, j]
        better = tj < best_t
        best_t[better] = tj[better]
        best_i[better] = (j[better] + s).astype(np.int32)
    return best_t, best_i


def box_normals(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Outward normals (R, 3) of hit ``points`` (R, 3) on boxes with corners ``lo``/``hi`` (R, 3):
    the normal of the face nearest the point."""
    d = np.concatenate([np.abs(points - lo), np.abs(points - hi)], axis=1)  # (R, 6)
    face = np.argmin(d, axis=1)
    n = np.zeros_like(points)
    sign = np.where(face < 3, -1.0, 1.0).astype(np.float32)
    n[np.arange(len(points)), face % 3] = sign
    return n


def intersect_cylinders(
    origin: np.ndarray, dirs: np.ndarray, cxy: np.ndarray, r: np.ndarray, z0: np.ndarray, z1: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays vs vertical finite cylinders (centre ``cxy`` (K, 2), radius ``r``, heights ``z0``..``z1``
    (K,)), side and top cap. Returns t (R,), index (R,) int32 (-1 none), cap (R,) bool (top-cap hit).
    """
    R = len(dirs)
    best_t = np.full(R, INF, dtype=np.float32)
    best_i = np.full(R, -1, dtype=np.int32)
    best_cap = np.zeros(R, dtype=bool)
    if len(cxy) == 0 or R == 0:
        return best_t, best_i, best_cap
    dx, dy, dz = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    a = np.maximum(dx * dx + dy * dy, 1e-12)
    inv_dz = _safe_inverse(dirs[:, 2])[:, None]
    rows = np.arange(R)
    for s in range(0, len(cxy), CHUNK):
        c = cxy[s : s + CHUNK]
        ox = (origin[0] - c[:, 0])[None]
        oy = (origin[1] - c[:, 1])[None]
        rr = r[s : s + CHUNK][None]
        zz0 = z0[s : s + CHUNK][None]
        zz1 = z1[s : s + CHUNK][None]
        b = dx * ox + dy * oy  # half of the usual b
        cc = ox * ox + oy * oy - rr * rr
        disc = b * b - a * cc
        ok = disc >= 0
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        z = origin[2] + t * dz
        t_side = np.where(ok & (t > T_EPS) & (z >= zz0) & (z <= zz1), t, INF)
        tc = (zz1 - origin[2]) * inv_dz
        px = ox + tc * dx
        py = oy + tc * dy
        cap = (tc > T_EPS) & (px * px + py * py <= rr * rr) & (origin[2] > zz1)
        t_cap = np.where(cap, tc, INF)
        tt = np.minimum(t_side, t_cap)
        j = np.argmin(tt, axis=1)
        tj = tt[rows, j]
        better = tj < best_t
        best_t[better] = tj[better]
        best_i[better] = (j[better] + s).astype(np.int32)
        best_cap[better] = (t_cap[rows, j] <= t_side[rows, j])[better]
    return best_t, best_i, best_cap


def intersect_ellipsoids(
    origin: np.ndarray, dirs: np.ndarray, c: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rays vs axis-aligned ellipsoids (centres ``c``, semi-axes ``radii`` (E, 3)) -> t (R,), index (R,)."""
    R = len(dirs)
    best_t = np.full(R, INF, dtype=np.float32)
    best_i = np.full(R, -1, dtype=np.int32)
    if len(c) == 0 or R == 0:
        return best_t, best_i
    rows = np.arange(R)
    for s in range(0, len(c), CHUNK):
        inv_r = (1.0 / radii[s : s + CHUNK]).astype(np.float32)  # (E, 3)
        o = (origin[None] - c[s : s + CHUNK]) * inv_r  # (E, 3)
        a = np.zeros((R, len(o)), dtype=np.float32)
        b = np.zeros_like(a)
        for k in range(3):
            dk = dirs[:, k : k + 1] * inv_r[None, :, k]
            a += dk * dk
            b += dk * o[None, :, k]
        cc = (o * o).sum(axis=1)[None] - 1.0
        disc = b * b - a * cc
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
        t = np.where((disc >= 0) & (t > T_EPS), t, INF)
        j = np.argmin(t, axis=1)
        tj = t[rows, j]
        better = tj < best_t
        best_t[better] = tj[better]
        best_i[better] = (j[better] + s).astype(np.int32)
    return best_t, best_i


def tile_groups(rows: int, cols: int, tile_rows: int, tile_cols: int) -> list[np.ndarray]:
    """Flat (row-major) ray indices of a (rows, cols) ray grid cut into tiles: the ray groups that
    :func:`cast_rays` culls the scene for."""
    idx = np.arange(rows * cols).reshape(rows, cols)
    return [
        idx[r : r + tile_rows, c : c + tile_cols].ravel()
        for r in range(0, rows, tile_rows)
        for c in range(0, cols, tile_cols)
    ]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _group_keep(polar, origin, d, az, h, max_t, ground):
    """Per kind, indices of primitives that rays ``d`` (G, 3) from ``origin`` can hit (conservative):
    within the rays' azimuth sector and within their reach (ground-limited for downward rays).
    ``az`` / ``h``: the rays' azimuths and horizontal norms (G,). ``polar``: per kind (azimuth,
    distance - radius, angular half-size, inside, top) of the primitives."""
    hmax = float(h.max())
    reach = max_t
    dz = d[:, 2]
    if ground and dz.max() < -1e-4:
        reach = min(max_t, float(np.max(origin[2] / -dz)))
    reach_xy = reach * hmax
    up = float(dz.min())
    up_tan = up / max(hmax, 1e-6) if up > 1e-3 else 0.0  # all rays rise at least this slope
    cone = h.min() > 0.2
    if cone:
        mid = float(np.arctan2(np.sin(az).sum(), np.cos(az).sum()))
        half = float(np.abs(_wrap(az - mid)).max()) + 1e-3
        cone = half < np.pi / 2
    out = []
    for obj_az, gap, slack, inside, top in polar:
        keep = gap <= reach_xy
        if up_tan > 0:  # rising rays pass over primitives whose top they cannot reach
            keep &= gap * up_tan <= top - origin[2]
        if cone:
            keep &= inside | (np.abs(_wrap(obj_az - mid)) - slack <= half)
        out.append(np.flatnonzero(keep))
    return out


def cast_rays(
    scene: Scene, origin: np.ndarray, dirs: np.ndarray, max_t: float = np.inf, groups: list[np.ndarray] | None = None
) -> Hits:
    """Nearest hits of rays from ``origin`` (3,) along unit ``dirs`` (R, 3), map frame, metres.

    ``groups`` (lists of ray indices, e.g. image tiles from :func:`tile_groups`): the scene is culled
    to the primitives each group can reach before the dense (rays x primitives) tests.
    """
    origin = np.asarray(origin, dtype=np.float32)
    dirs = np.asarray(dirs, dtype=np.float32)
    R = len(dirs)
    if groups is None:
        groups = [np.arange(R)]
    bx, cy, el = scene.boxes, scene.cylinders, scene.ellipsoids
    polar = []
    for tab in (bx, cy, el):
        c, r = tab.bounds_xy()
        rel = c - origin[None, :2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        slack = np.arcsin(np.clip(r / np.maximum(dist, 1e-9), 0.0, 1.0))
        polar.append((np.arctan2(rel[:, 1], rel[:, 0]), dist - r, slack, dist <= r, tab.top()))
    tb = np.full(R, INF, np.float32)
    tc = np.full(R, INF, np.float32)
    te = np.full(R, INF, np.float32)
    ib = np.full(R, -1, np.int32)
    ic = np.full(R, -1, np.int32)
    ie = np.full(R, -1, np.int32)
    cap = np.zeros(R, bool)
    lim = float(max_t) if np.isfinite(max_t) else 1e6
    # Work in group order, so that every group is a contiguous slice (views, no gathers).
    perm = np.concatenate(groups) if len(groups) > 1 else None
    dp = dirs[perm] if perm is not None else dirs
    az_all = np.arctan2(dp[:, 1], dp[:, 0])
    h_all = np.hypot(dp[:, 0], dp[:, 1])
    start = 0
    for g in groups:
        sl = slice(start, start + len(g))
        start += len(g)
        d = dp[sl]
        kb, kc, ke = _group_keep(polar, origin, d, az_all[sl], h_all[sl], lim, scene.ground)
        t, i = intersect_boxes(origin, d, bx.lo[kb], bx.hi[kb])
        tb[sl], ib[sl] = t, np.where(i >= 0, kb[np.maximum(i, 0)] if len(kb) else -1, -1)
        t, i, cp = intersect_cylinders(origin, d, cy.cxy[kc], cy.r[kc], cy.z0[kc], cy.z1[kc])
        tc[sl], ic[sl], cap[sl] = t, np.where(i >= 0, kc[np.maximum(i, 0)] if len(kc) else -1, -1), cp
        t, i = intersect_ellipsoids(origin, d, el.c[ke], el.radii[ke])
        te[sl], ie[sl] = t, np.where(i >= 0, ke[np.maximum(i, 0)] if len(ke) else -1, -1)
    if perm is not None:  # back to the caller's ray order
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))
        tb, ib, tc, ic, cap, te, ie = (a[inv] for a in (tb, ib, tc, ic, cap, te, ie))
    if scene.ground:
        tg = np.where(dirs[:, 2] < -1e-6, -origin[2] / np.minimum(dirs[:, 2], -1e-6), INF).astype(np.float32)
        tg = np.where(tg > T_EPS, tg, INF)
    else:
        tg = np.full(R, INF, dtype=np.float32)
    stack = np.stack([tg, tb, tc, te], axis=1)
    which = np.argmin(stack, axis=1)
    t = stack[np.arange(R), which]
    hit = t < max_t
    kind = np.where(hit, which + 1, NONE).astype(np.int8)
    index = np.full(R, -1, dtype=np.int32)
    index[kind == BOX] = ib[kind == BOX]
    index[kind == CYL] = ic[kind == CYL]
    index[kind == ELL] = ie[kind == ELL]
    t = np.where(hit, t, INF).astype(np.float32)
    point = origin[None] + dirs * np.where(hit, t, 0.0)[:, None]
    normal = np.zeros((R, 3), dtype=np.float32)
    normal[kind == GROUND, 2] = 1.0
    m = kind == BOX
    if m.any():
        j = index[m]
        normal[m] = box_normals(point[m], bx.lo[j], bx.hi[j])
    m = kind == CYL
    if m.any():
        j = index[m]
        n = np.zeros((int(m.sum()), 3), dtype=np.float32)
        rel = point[m, :2] - cy.cxy[j]
        n[:, :2] = rel / np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-6)
        n[cap[m]] = (0.0, 0.0, 1.0)
        normal[m] = n
    m = kind == ELL
    if m.any():
        j = index[m]
        rad = el.radii[j]
        gr = (point[m] - el.c[j]) / (rad * rad)
        normal[m] = gr / np.maximum(np.linalg.norm(gr, axis=1, keepdims=True), 1e-9)
    return Hits(t=t, kind=kind, index=index, normal=normal, point=point.astype(np.float32))
