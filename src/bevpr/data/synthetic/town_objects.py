"""Static objects of the town: buildings, parks, dirt lots, street trees, street lights, parking spots.

:class:`TownObjects` collects primitive rows (see :mod:`bevpr.data.synthetic.scene`) while the town is
laid out; every random draw comes from the one generator it is given, so a town is a pure function of
its seed and parameters.
"""

from __future__ import annotations

import numpy as np

from bevpr.data.synthetic.scene import Mat
from bevpr.data.synthetic.textures import ROOF_PALETTE, FacadeAtlas


class TownObjects:
    """Primitive rows of the static town. ``foliage[k]`` marks ellipsoid ``k`` as a tree canopy or
    bush (seasonal foliage). ``parking`` rows: x, y, axis (0: road along x, 1: along y); ``small``:
    sidewalk spots (x, y) for bins and crates; ``walk``: sidewalk centre segments x0, y0, x1, y1."""

    def __init__(self, rng: np.random.Generator, atlas: FacadeAtlas, n_common: int, n_types: int, shared: float):
        self.rng = rng
        self.atlas = atlas
        self.n_common, self.n_types, self.shared = n_common, n_types, shared
        self.boxes: list[dict] = []
        self.cyls: list[dict] = []
        self.ells: list[dict] = []
        self.foliage: list[bool] = []
        self.parking: list[tuple[float, float, int]] = []
        self.small: list[tuple[float, float]] = []
        self.walk: list[tuple[float, float, float, float]] = []

    # ------------------------------------------------------------------ single objects
    def tree(self, px: float, py: float, scale: float = 1.0) -> None:
        rng = self.rng
        h = rng.uniform(3.0, 5.5) * scale
        rr = rng.uniform(1.4, 2.6) * scale
        rz = rng.uniform(1.2, 2.2) * scale
        cz = max(h, 2.7 + rz)
        self.cyls.append(
            {"cxy": (px, py), "r": rng.uniform(0.12, 0.25), "z0": 0.0, "z1": cz, "mat": Mat.TRUNK,
             "color0": (0.35, 0.25, 0.17)}
        )  # fmt: skip
        self.ells.append(
            {"c": (px, py, cz), "radii": (rr, rr, rz), "mat": Mat.FOLIAGE, "tex": int(rng.integers(3)),
             "param": (rng.uniform(0.8, 1.2), 0, 0, 0)}
        )  # fmt: skip
        self.foliage.append(True)

    def bush(self, px: float, py: float) -> None:
        rng = self.rng
        r = rng.uniform(0.5, 1.2)
        self.ells.append(
            {"c": (px, py, 0.3 * r), "radii": (r, r * rng.uniform(0.8, 1.3), 0.8 * r), "mat": Mat.FOLIAGE,
             "tex": int(rng.integers(3)), "param": (rng.uniform(0.7, 1.0), 0, 0, 0)}
        )  # fmt: skip
        self.foliage.append(True)

    def fence(self, ax: float, ay: float, bx: float, by: float) -> None:
        rng = self.rng
        h, t = rng.uniform(0.9, 1.8), 0.06
        col = [(0.55, 0.4, 0.25), (0.3, 0.3, 0.32), (0.85, 0.85, 0.82)][int(rng.integers(3))]
        self.boxes.append(
            {"lo": (min(ax, bx) - t, min(ay, by) - t, 0.0), "hi": (max(ax, bx) + t, max(ay, by) + t, h),
             "mat": Mat.FENCE, "color0": col, "param": (rng.uniform(0.12, 0.3), 0, 0, 0)}
        )  # fmt: skip

    def street_light(self, q: np.ndarray, towards_road: np.ndarray) -> None:
        h = self.rng.uniform(5.0, 7.5)
        self.cyls.append(
            {"cxy": tuple(q), "r": 0.09, "z0": 0.0, "z1": h, "mat": Mat.POLE, "color0": (0.45, 0.46, 0.48)}
        )
        arm = q + 1.2 * towards_road
        lo, hi = np.minimum(q, arm) - 0.12, np.maximum(q, arm) + 0.12
        self.boxes.append({"lo": (*lo, h - 0.25), "hi": (*hi, h), "mat": Mat.PLAIN, "color0": (0.35, 0.35, 0.37)})

    # ------------------------------------------------------------------ cells between roads
    def cell(self, rect: tuple[float, float, float, float]) -> str:
        """Fill one cell (x0, x1, y0, y1) with buildings, a park or a fenced dirt lot; returns the kind."""
        rng = self.rng
        ax0, ax1, ay0, ay1 = rect
        u = rng.random()
        kind = "buildings" if u < 0.72 else ("park" if u < 0.9 else "lot")
        if kind == "buildings":
            self._buildings(rect)
        elif kind == "park":
            area = (ax1 - ax0) * (ay1 - ay0)
            for _ in range(int(area / 60) + 1):
                self.tree(rng.uniform(ax0 + 1, ax1 - 1), rng.uniform(ay0 + 1, ay1 - 1), rng.uniform(0.9, 1.4))
            for _ in range(int(area / 40) + 1):
                self.bush(rng.uniform(ax0 + 1, ax1 - 1), rng.uniform(ay0 + 1, ay1 - 1))
            if rng.random() < 0.6:
                self.fence(ax0, ay0, ax1, ay0)
                self.fence(ax0, ay1, ax1, ay1)
        else:  # fenced dirt lot with a shed
            self.fence(ax0, ay0, ax1, ay0)
            self.fence(ax0, ay1, ax1, ay1)
            self.fence(ax0, ay0, ax0, ay1)
            self.fence(ax1, ay0, ax1, ay1)
            w, d = rng.uniform(3, 6), rng.uniform(3, 5)
            cx = rng.uniform(ax0 + w / 2 + 0.5, max(ax1 - w / 2 - 0.5, ax0 + w / 2 + 0.6))
            cy = (ay0 + ay1) / 2
            self.boxes.append(
                {"lo": (cx - w / 2, cy - d / 2, 0), "hi": (cx + w / 2, cy + d / 2, rng.uniform(2.5, 3.5)),
                 "mat": Mat.FACADE, "tex": int(rng.integers(self.n_types)), "color0": (1, 1, 1),
                 "color1": ROOF_PALETTE[int(rng.integers(len(ROOF_PALETTE)))]}
            )  # fmt: skip
        return kind

    def _buildings(self, rect: tuple[float, float, float, float]) -> None:
        """Buildings along the cell's longer side (varied widths, heights, setbacks, types)."""
        rng = self.rng
        ax0, ax1, ay0, ay1 = rect
        along_x = (ax1 - ax0) >= (ay1 - ay0)
        a0, a1 = (ax0, ax1) if along_x else (ay0, ay1)
        b0, b1 = (ay0, ay1) if along_x else (ax0, ax1)
        # one row (shallow cells) or two back-to-back rows facing opposite roads
        rows_b = [(b0, b1)] if b1 - b0 < 18 else [(b0, (b0 + b1) / 2 - 0.5), ((b0 + b1) / 2 + 0.5, b1)]
        for rb0, rb1 in rows_b:
            a = a0
            while a < a1 - 3:
                w = min(rng.uniform(5, 14), a1 - a)
                if a1 - (a + w) < 3:
                    w = a1 - a
                if rng.random() < 0.1:  # gap with a bush
                    self.bush(*((a + w / 2, (rb0 + rb1) / 2) if along_x else ((rb0 + rb1) / 2, a + w / 2)))
                    a += w
                    continue
                common = rng.random() < self.shared
                t = int(rng.integers(self.n_common)) if common else int(rng.integers(self.n_common, self.n_types))
                h = int(rng.integers(1, 7)) * float(self.atlas.period[t, 1]) + rng.uniform(0.2, 0.8)
                sb0, sb1 = rng.uniform(0, 1.5), rng.uniform(0, 1.5)
                lo_a, hi_a = a + 0.2 * rng.random(), a + w - 0.2 * rng.random()
                lo_b, hi_b = rb0 + sb0, rb1 - sb1
                if hi_b - lo_b < 3:
                    lo_b, hi_b = rb0, rb1
                lo = (lo_a, lo_b, 0.0) if along_x else (lo_b, lo_a, 0.0)
                hi = (hi_a, hi_b, h) if along_x else (hi_b, hi_a, h)
                tint = (1.0, 1.0, 1.0) if t < self.n_common else tuple(rng.uniform(0.85, 1.15, 3))
                self.boxes.append(
                    {"lo": lo, "hi": hi, "mat": Mat.FACADE, "tex": t, "color0": tint,
                     "color1": ROOF_PALETTE[int(rng.integers(len(ROOF_PALETTE)))], "param": (rng.uniform(0, 10), 0, 0, 0)}
                )  # fmt: skip
                a += w

    # ------------------------------------------------------------------ along roads
    def along_road(self, road: np.ndarray, nodes: np.ndarray, half: float, sw: float) -> None:
        """Sidewalk paths, parking spots, street trees, lights and small-object spots along one road
        segment (x0, y0, x1, y1, width), keeping intersections (``nodes`` (K, 2)) clear."""
        rng = self.rng
        x0, y0, x1, y1 = (float(v) for v in road[:4])
        axis = 0 if abs(y1 - y0) < 1e-6 else 1
        L = abs(x1 - x0) + abs(y1 - y0)
        d = np.array([x1 - x0, y1 - y0]) / max(L, 1e-9)
        nrm = np.array([-d[1], d[0]])
        start = np.array([x0, y0])

        def clear_of_nodes(p: np.ndarray, margin: float) -> bool:
            return bool(np.min(np.linalg.norm(nodes - p[None], axis=1)) > margin)

        for side in (-1.0, 1.0):
            off = side * (half + sw / 2) * nrm
            self.walk.append((*(start + off), *(start + d * L + off)))
            s = rng.uniform(3, 8)
            while s < L - 3:
                p = start + d * s
                if clear_of_nodes(p, half + 4.5):
                    self.parking.append((*(p + side * (half - 0.8) * nrm), axis))
                s += 6.0
            s = rng.uniform(2, 10)
            while s < L - 2:
                p = start + d * s
                if clear_of_nodes(p, half + sw + 0.5):
                    q = p + side * (half + sw * 0.55) * nrm
                    u = rng.random()
                    if u < 0.35:
                        self.tree(*q)
                    elif u < 0.55:
                        self.street_light(q, -side * nrm)
                    elif u < 0.75:
                        self.small.append(tuple(p + side * (half + 0.6) * nrm))
                s += rng.uniform(6, 14)
