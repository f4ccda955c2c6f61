"""Objects of one session: parked cars and small objects (resampled by ``structure_change``),
construction sites, seasonal foliage, and moving cars and pedestrians."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bevpr.data.synthetic.scene import Mat, Scene, Table, make_table
from bevpr.data.synthetic.textures import FOLIAGE_SCALE
from bevpr.data.synthetic.world import Town

CAR_COLORS = np.array(
    [[0.8, 0.1, 0.1], [0.1, 0.2, 0.6], [0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.55], [0.8, 0.7, 0.2],
     [0.2, 0.45, 0.25], [0.6, 0.3, 0.1], [0.85, 0.85, 0.8], [0.3, 0.3, 0.35]],
    np.float32,
)  # fmt: skip
SMALL_COLORS = np.array([[0.2, 0.35, 0.2], [0.3, 0.3, 0.32], [0.15, 0.25, 0.55], [0.6, 0.45, 0.25]], np.float32)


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


def _parked_and_small(town: Town, spec: Mapping, seed: int, rng: np.random.Generator) -> tuple[list, list]:
    """Box and cylinder rows of this session's parked cars and small sidewalk objects."""
    change = float(spec["structure_change"])
    occ, par = _objects_state(
        len(town.parking), np.random.default_rng([seed, 21]), rng, change, float(spec["parked_occupancy"])
    )
    rows: list[dict] = []
    for (x, y, axis), o, p in zip(town.parking, occ, par):
        if not o:
            continue
        shift = (p[3] - 0.5) * 1.2
        x2, y2 = (x + shift, y) if axis == 0 else (x, y + shift)
        rows += car_rows(x2, y2, int(axis), 3.8 + p[0], 1.7 + 0.2 * p[1], CAR_COLORS[int(p[2] * len(CAR_COLORS))])
    occ, par = _objects_state(len(town.small_spots), np.random.default_rng([seed, 22]), rng, change, 0.7)
    cyl_rows: list[dict] = []
    for (x, y), o, p in zip(town.small_spots, occ, par):
        if not o:
            continue
        col = SMALL_COLORS[int(p[2] * len(SMALL_COLORS))]
        if p[0] < 0.5:  # bin
            cyl_rows.append(
                {"cxy": (x, y), "r": 0.28 + 0.1 * p[1], "z0": 0.0, "z1": 0.9 + 0.3 * p[3], "mat": Mat.PLAIN,
                 "color0": col}
            )  # fmt: skip
        else:  # crate / bench / electrical box
            w = 0.5 + 1.2 * p[1]
            rows.append(
                {"lo": (x - w / 2, y - w / 2, 0.0), "hi": (x + w / 2, y + w / 2, 0.5 + 0.9 * p[3]), "mat": Mat.PLAIN,
                 "color0": col}
            )  # fmt: skip
    return rows, cyl_rows


def construction_sites(boxes: Table, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, list[dict]]:
    """Heavy structural change: ``fraction`` of the buildings (facade boxes taller than 3 m) become
    construction sites: half of them demolished (a fenced lot with site containers), half wrapped in
    scaffolding (a slatted box 0.8 m around the building, to its full height).

    Returns (keep (M,) bool mask over ``boxes``, new box rows)."""
    keep = np.ones(len(boxes), dtype=bool)
    rows: list[dict] = []
    cand = np.flatnonzero((boxes.mat == Mat.FACADE) & (boxes.hi[:, 2] > 3.0))
    if fraction <= 0 or len(cand) == 0:
        return keep, rows
    pick = cand[rng.random(len(cand)) < fraction]
    for j in pick:
        lo, hi = boxes.lo[j].astype(np.float64), boxes.hi[j].astype(np.float64)
        if rng.random() < 0.5:  # demolished
            keep[j] = False
            for (ax, ay), (bx, by) in (((lo[0], lo[1]), (hi[0], lo[1])), ((lo[0], hi[1]), (hi[0], hi[1])),
                                       ((lo[0], lo[1]), (lo[0], hi[1])), ((hi[0], lo[1]), (hi[0], hi[1]))):  # fmt: skip
                rows.append(
                    {"lo": (min(ax, bx) - 0.05, min(ay, by) - 0.05, 0.0), "hi": (max(ax, bx) + 0.05, max(ay, by) + 0.05, 2.0),
                     "mat": Mat.FENCE, "color0": (0.9, 0.55, 0.15), "param": (0.15, 0, 0, 0)}
                )  # fmt: skip
            for _ in range(int(rng.integers(1, 4))):
                c = rng.uniform(lo[:2] + 1.5, np.maximum(hi[:2] - 1.5, lo[:2] + 1.6))
                ext = np.array([3.0, 1.2]) if rng.random() < 0.5 else np.array([1.2, 3.0])
                col = SMALL_COLORS[int(rng.integers(len(SMALL_COLORS)))] * 1.3
                rows.append({"lo": (*(c - ext), 0.0), "hi": (*(c + ext), 2.6), "mat": Mat.PLAIN, "color0": col})
        else:  # scaffolding
            rows.append(
                {"lo": (lo[0] - 0.8, lo[1] - 0.8, 0.0), "hi": (hi[0] + 0.8, hi[1] + 0.8, hi[2] + 0.5), "mat": Mat.FENCE,
                 "color0": (0.75, 0.75, 0.7), "param": (0.6, 0, 0, 0)}
            )  # fmt: skip
    return keep, rows


def session_static_scene(town: Town, spec: Mapping, seed: int, rng: np.random.Generator) -> Scene:
    """Static world plus this session's parked cars, small objects and construction sites, with
    seasonal foliage."""
    rows, cyl_rows = _parked_and_small(town, spec, seed, rng)
    keep, site_rows = construction_sites(town.boxes, float(spec["construction"]), rng)
    ell = town.ellipsoids
    scale = FOLIAGE_SCALE[str(spec["season"])]
    cols = {k: v.copy() for k, v in ell.cols.items()}
    f = town.foliage
    cols["radii"][f] *= scale
    if scale < 1:  # keep canopies at their height, shrink them around the centre
        cols["c"][f, 2] = np.maximum(cols["c"][f, 2], 0.2)
    return Scene(
        boxes=Table.concat("boxes", [town.boxes.select(keep), make_table("boxes", rows + site_rows)]),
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
