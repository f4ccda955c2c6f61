"""Scene primitives and vectorized analytic ray intersection (numpy, float32 hot paths).

A scene is three tables of primitives in the map frame (x, y, z metres, z up; the ground is the
plane z = 0):

* boxes: axis-aligned, ``lo`` / ``hi`` corners (M, 3);
* cylinders: vertical, centre ``cxy`` (K, 2), radius ``r`` (K,), from ``z0`` to ``z1`` (K,);
* ellipsoids: centre ``c`` (E, 3), semi-axes ``radii`` (E, 3) (axis-aligned).

Every primitive also carries appearance columns: ``mat`` (material id, see :class:`Mat`),
``color0`` / ``color1`` (RGB albedo in [0, 1]), ``tex`` (texture id, e.g. building type) and
``param`` (4 floats, material specific). Ray intersection is in :mod:`bevpr.data.synthetic.raycast`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class Mat:
    """Material ids (index into :data:`LIDAR_REFLECTIVITY`)."""

    GROUND = 0
    FACADE = 1
    CAR = 2
    GLASS = 3
    FENCE = 4
    FOLIAGE = 5
    TRUNK = 6
    POLE = 7
    PLAIN = 8
    SKIN = 9


# LiDAR reflectivity per material (ground handled per texel class in the renderer).
LIDAR_REFLECTIVITY = np.array([0.25, 0.45, 0.8, 0.1, 0.35, 0.3, 0.3, 0.6, 0.5, 0.4], dtype=np.float32)

APPEARANCE_COLUMNS = {
    "mat": ((), np.int16),
    "color0": ((3,), np.float32),
    "color1": ((3,), np.float32),
    "tex": ((), np.int16),
    "param": ((4,), np.float32),
}
GEOMETRY_COLUMNS = {
    "boxes": {"lo": ((3,), np.float32), "hi": ((3,), np.float32)},
    "cylinders": {"cxy": ((2,), np.float32), "r": ((), np.float32), "z0": ((), np.float32), "z1": ((), np.float32)},
    "ellipsoids": {"c": ((3,), np.float32), "radii": ((3,), np.float32)},
}


class Table:
    """A column store of one primitive kind: ``{name: array with leading dim N}``."""

    def __init__(self, kind: str, columns: dict[str, np.ndarray] | None = None):
        self.kind = kind
        spec = {**GEOMETRY_COLUMNS[kind], **APPEARANCE_COLUMNS}
        if columns is None:
            columns = {k: np.zeros((0, *shape), dtype=dt) for k, (shape, dt) in spec.items()}
        self.cols = {k: np.asarray(columns[k], dtype=spec[k][1]).reshape(-1, *spec[k][0]) for k in spec}

    def __len__(self) -> int:
        return len(self.cols["mat"])

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("cols")
        if cols is not None and name in cols:
            return cols[name]
        raise AttributeError(name)

    def select(self, index: np.ndarray) -> Table:
        """Rows by boolean mask or integer index -> new table."""
        return Table(self.kind, {k: v[index] for k, v in self.cols.items()})

    @staticmethod
    def concat(kind: str, tables: list[Table]) -> Table:
        tables = [t for t in tables if t is not None and len(t)]
        if not tables:
            return Table(kind)
        return Table(kind, {k: np.concatenate([t.cols[k] for t in tables]) for k in tables[0].cols})

    def top(self) -> np.ndarray:
        """Highest z (N,) of each primitive, metres."""
        if self.kind == "boxes":
            return self.hi[:, 2]
        if self.kind == "cylinders":
            return self.z1
        return self.c[:, 2] + self.radii[:, 2]

    def bounds_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding circle in the ground plane: centre (N, 2) and radius (N,), metres."""
        if self.kind == "boxes":
            c = 0.5 * (self.lo[:, :2] + self.hi[:, :2])
            return c, 0.5 * np.linalg.norm(self.hi[:, :2] - self.lo[:, :2], axis=1)
        if self.kind == "cylinders":
            return self.cxy, self.r
        return self.c[:, :2], self.radii[:, :2].max(axis=1)


def make_table(kind: str, rows: list[dict]) -> Table:
    """Build a table from a list of row dicts (geometry + appearance keys; missing appearance = 0)."""
    if not rows:
        return Table(kind)
    spec = {**GEOMETRY_COLUMNS[kind], **APPEARANCE_COLUMNS}
    cols = {}
    for k, (shape, dt) in spec.items():
        default = np.zeros(shape, dtype=dt)
        cols[k] = np.array([r.get(k, default) for r in rows], dtype=dt).reshape(len(rows), *shape)
    return Table(kind, cols)


@dataclass
class Scene:
    """All primitives of one rendered instant (static world + session objects + movers)."""

    boxes: Table
    cylinders: Table
    ellipsoids: Table
    ground: bool = True

    def near(self, xy: np.ndarray, radius: float) -> Scene:
        """Primitives whose bounding circle comes within ``radius`` metres of map point ``xy`` (2,)."""
        out = []
        for t in (self.boxes, self.cylinders, self.ellipsoids):
            c, r = t.bounds_xy()
            keep = np.linalg.norm(c - xy[None], axis=1) - r < radius
            out.append(t.select(keep))
        return Scene(*out, ground=self.ground)
