"""The static city: ground (road, sidewalk, yards), buildings, trees, poles, signs, curbs and parked cars."""

from __future__ import annotations

import numpy as np

from .meshes import Mesh, MeshSet, instances, unit_box, unit_cylinder, unit_sphere
from .scene import MATERIAL, PARKING_OFFSET, ROAD_HALF_WIDTH, SIDEWALK_EDGE, StreetGrid, Terrain, street_point

GROUND_STEP_M = 2.0
FACADES = ("concrete", "brick", "plaster", "glass")


class Parts:
    """Instance parameters gathered per (template, material), stamped out in one go at the end."""

    def __init__(self) -> None:
        self.rows: dict[tuple[str, str], list[list[float]]] = {}

    def add(self, template: str, material: str, x: float, y: float, z: float,
            sx: float, sy: float, sz: float, yaw: float = 0.0) -> None:
        self.rows.setdefault((template, material), []).append([x, y, z, sx, sy, sz, yaw])

    def into(self, meshes: MeshSet) -> None:
        templates = {"box": unit_box(), "cylinder": unit_cylinder(), "sphere": unit_sphere()}
        for (template, material), rows in sorted(self.rows.items()):
            a = np.array(rows)
            meshes.add(MATERIAL[material], instances(templates[template], a[:, :3], a[:, 3:6], a[:, 6]))


def lay_out_static(entropy: list[int], grid: StreetGrid, terrain: Terrain,
                   extent: tuple[float, float, float, float]) -> dict[int, Mesh]:
    """Material id -> merged mesh of everything that does not move, inside ``extent``."""
    meshes, parts = MeshSet(), Parts()
    kinds = _block_kinds(entropy, grid)
    _ground(meshes, grid, terrain, extent, kinds)
    xmin, xmax, ymin, ymax = extent
    for i in range(len(grid.xs) - 1):
        for j in range(len(grid.ys) - 1):
            x0, x1 = grid.xs[i] + SIDEWALK_EDGE, grid.xs[i + 1] - SIDEWALK_EDGE
            y0, y1 = grid.ys[j] + SIDEWALK_EDGE, grid.ys[j + 1] - SIDEWALK_EDGE
            if x1 > xmin and x0 < xmax and y1 > ymin and y0 < ymax:
                _block(np.random.default_rng([*entropy, 1, i, j]), parts, terrain, kinds[i, j], x0, x1, y0, y1)
    for axis in (0, 1):
        lo, hi = (xmin, xmax) if axis == 0 else (ymin, ymax)
        across = (ymin, ymax) if axis == 0 else (xmin, xmax)
        cross = grid.crossings(axis)
        for k, line in enumerate(grid.lines(axis)):
            if not across[0] - SIDEWALK_EDGE < line < across[1] + SIDEWALK_EDGE:
                continue
            for m in range(len(cross) - 1):
                if cross[m + 1] > lo and cross[m] < hi:
                    rng = np.random.default_rng([*entropy, 2, axis, k, m])
                    _street_segment(rng, parts, terrain, axis, line, cross[m], cross[m + 1])
    parts.into(meshes)
    return meshes.merged()


def _block_kinds(entropy: list[int], grid: StreetGrid) -> np.ndarray:
    """Per block: 0 buildings, 1 park, 2 parking lot (mostly buildings, as in a city centre)."""
    rng = np.random.default_rng([*entropy, 0])
    return rng.choice(3, size=(len(grid.xs) - 1, len(grid.ys) - 1), p=[0.8, 0.12, 0.08])


def _axis_coords(lo: float, hi: float, lines: np.ndarray) -> np.ndarray:
    """Grid coordinates every GROUND_STEP_M plus the road and sidewalk edges, so no cell straddles an edge."""
    edges = (lines[:, None] + np.array([-SIDEWALK_EDGE, -ROAD_HALF_WIDTH, ROAD_HALF_WIDTH, SIDEWALK_EDGE])).ravel()
    edges = edges[(edges > lo) & (edges < hi)]
    uniform = np.linspace(lo, hi, int(np.ceil((hi - lo) / GROUND_STEP_M)) + 1)
    if len(edges):
        uniform = uniform[np.abs(uniform[:, None] - edges[None]).min(axis=1) > 0.3 * GROUND_STEP_M]
    return np.sort(np.concatenate([uniform, edges, [lo, hi]]))


def _band(centres: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """0 on the road, 1 on the sidewalk, 2 elsewhere, by distance to the nearest street line."""
    d = np.abs(centres[:, None] - lines[None]).min(axis=1)
    return np.where(d < ROAD_HALF_WIDTH, 0, np.where(d < SIDEWALK_EDGE, 1, 2))


def _ground(meshes: MeshSet, grid: StreetGrid, terrain: Terrain, extent: tuple[float, float, float, float],
            kinds: np.ndarray) -> None:
    """A height-field mesh over ``extent``, split by surface: road, sidewalk, and the yards of each block."""
    xmin, xmax, ymin, ymax = extent
    gx, gy = _axis_coords(xmin, xmax, grid.xs), _axis_coords(ymin, ymax, grid.ys)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    V = np.stack([X, Y, terrain.height(X, Y)], -1).reshape(-1, 3)
    cx, cy = (gx[1:] + gx[:-1]) / 2, (gy[1:] + gy[:-1]) / 2
    band = np.minimum(_band(cx, grid.xs)[:, None], _band(cy, grid.ys)[None])
    bi = np.clip(np.searchsorted(grid.xs, cx) - 1, 0, kinds.shape[0] - 1)
    bj = np.clip(np.searchsorted(grid.ys, cy) - 1, 0, kinds.shape[1] - 1)
    yard = np.where(kinds[bi[:, None], bj[None]] == 2, MATERIAL["parking"], MATERIAL["terrain"])
    material = np.where(band == 0, MATERIAL["road"], np.where(band == 1, MATERIAL["sidewalk"], yard)).ravel()
    ny = len(gy)
    i, j = np.meshgrid(np.arange(len(gx) - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    quads = np.stack([np.stack([a, a + ny, a + 1], 1), np.stack([a + 1, a + ny, a + ny + 1], 1)], 1)
    for m in np.unique(material):
        T = quads[material == m].reshape(-1, 3)
        used, T = np.unique(T, return_inverse=True)
        meshes.add(int(m), (V[used], T.reshape(-1, 3)))


def _base(terrain: Terrain, x: float, y: float, reach: float) -> float:
    """Lowest ground within ``reach`` of (x, y), a little below it: objects must not float on slopes."""
    d = np.array([-reach, 0.0, reach])
    return float(terrain.height(x + d[:, None], y + d[None]).min()) - 0.3


def _block(rng: np.random.Generator, parts: Parts, terrain: Terrain, kind: int,
           x0: float, x1: float, y0: float, y1: float) -> None:
    if kind == 1:
        for _ in range(int((x1 - x0) * (y1 - y0) / 180.0)):
            _tree(rng, parts, terrain, rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2))
        return
    if kind == 2:
        for y in np.arange(y0 + 4.0, y1 - 4.0, 7.0):
            for x in np.arange(x0 + 3.0, x1 - 3.0, 2.7):
                if rng.random() < 0.6:
                    _car(rng, parts, terrain, x, y, np.pi / 2 + np.pi * rng.integers(2))
        return
    style = rng.uniform(6.0, 24.0)
    setback = rng.uniform(0.5, 6.0)
    facade = rng.choice(len(FACADES), p=[0.4, 0.25, 0.25, 0.1])
    half_depth = min(x1 - x0, y1 - y0) / 2
    # Sides as (start corner, along-side unit, inward unit, length); east and west rows are kept clear of the
    # corners, where the north and south rows already stand.
    corner = 0.0 if half_depth < 15 else setback + 10.0
    sides = [((x0, y0), (1, 0), (0, 1), x1 - x0, 0.0), ((x1, y1), (-1, 0), (0, -1), x1 - x0, 0.0),
             ((x1, y0), (0, 1), (-1, 0), y1 - y0, corner), ((x0, y1), (0, -1), (1, 0), y1 - y0, corner)]
    for (ox, oy), (ux, uy), (nx, ny), length, margin in sides:
        if setback > 1.2:
            _frontage(rng, parts, terrain, (ox, oy), (ux, uy), (nx, ny), length, min(setback - 0.6, 1.0))
        a = margin
        while a < length - margin - 6.0:
            width = min(rng.uniform(8.0, 28.0), length - margin - a)
            depth = rng.uniform(8.0, max(8.5, min(22.0, half_depth - setback)))
            back = setback + rng.uniform(-0.5, 0.5) + depth / 2
            cx, cy = ox + ux * (a + width / 2) + nx * back, oy + uy * (a + width / 2) + ny * back
            yaw = float(np.arctan2(uy, ux))
            z = _base(terrain, cx, cy, max(width, depth) / 2)
            height = float(np.clip(style * rng.uniform(0.6, 1.4), 3.5, 45.0)) + terrain.height(cx, cy) - z
            name = FACADES[facade if rng.random() < 0.7 else rng.integers(len(FACADES))]
            parts.add("box", name, cx, cy, z, width, depth, height, yaw)
            if rng.random() < 0.3:  # a set-back upper storey breaks the silhouette
                parts.add("box", "concrete", cx, cy, z + height, width * rng.uniform(0.4, 0.8),
                          depth * rng.uniform(0.4, 0.8), rng.uniform(2.0, 8.0), yaw)
            a += width + (rng.uniform(0.0, 5.0) if rng.random() < 0.6 else rng.uniform(8.0, 25.0))


def _frontage(rng: np.random.Generator, parts: Parts, terrain: Terrain, origin: tuple[float, float],
              along: tuple[float, float], inward: tuple[float, float], length: float, depth: float) -> None:
    """What stands between a sidewalk and the houses: runs of hedge, fence or low wall, with gaps (drives, paths)."""
    yaw = float(np.arctan2(along[1], along[0]))
    a = rng.uniform(0.0, 4.0)
    while a < length - 2.0:
        run = min(rng.uniform(4.0, 18.0), length - a)
        kind = rng.choice(4, p=[0.35, 0.25, 0.2, 0.2])  # hedge, fence, wall, nothing
        back = rng.uniform(0.3, depth) + 0.4
        cx = origin[0] + along[0] * (a + run / 2) + inward[0] * back
        cy = origin[1] + along[1] * (a + run / 2) + inward[1] * back
        z = _base(terrain, cx, cy, run / 2)
        lift = terrain.height(cx, cy) - z
        if kind == 0:
            parts.add("box", "foliage", cx, cy, z, run, rng.uniform(0.6, 1.3), rng.uniform(0.8, 1.9) + lift, yaw)
        elif kind == 1:
            height = rng.uniform(1.0, 1.6)
            parts.add("box", "pole", cx, cy, z + lift + 0.1, run, 0.05, height - 0.1, yaw)
            for t in np.arange(0.0, run + 1e-6, 2.5):
                px, py = cx + along[0] * (t - run / 2), cy + along[1] * (t - run / 2)
                parts.add("box", "pole", px, py, z, 0.1, 0.1, height + 0.05 + lift, yaw)
        elif kind == 2:
            parts.add("box", rng.choice(["brick", "concrete"]), cx, cy, z, run, 0.25, rng.uniform(0.4, 1.1) + lift,
                      yaw)
        a += run + (rng.uniform(2.5, 5.0) if rng.random() < 0.6 else 0.0)


def _tree(rng: np.random.Generator, parts: Parts, terrain: Terrain, x: float, y: float) -> None:
    z = terrain.height(x, y) - 0.2
    trunk_h, trunk_r, crown = rng.uniform(2.0, 4.0), rng.uniform(0.12, 0.3), rng.uniform(1.5, 3.5)
    parts.add("cylinder", "trunk", x, y, z, trunk_r, trunk_r, trunk_h + 0.5 * crown)
    parts.add("sphere", "foliage", x, y, z + trunk_h + crown, crown, crown * rng.uniform(0.8, 1.2),
              crown * rng.uniform(1.0, 1.4), rng.uniform(0, np.pi))


def _car(rng: np.random.Generator, parts: Parts, terrain: Terrain, x: float, y: float, yaw: float) -> None:
    length, width = rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.95)
    z = _base(terrain, x, y, length / 2) + 0.3
    if rng.random() < 0.15:  # a van
        parts.add("box", "car", x, y, z + 0.3, length * 1.2, width * 1.05, rng.uniform(1.7, 2.3), yaw)
        return
    parts.add("box", "car", x, y, z + 0.3, length, width, 0.8 + (terrain.height(x, y) - z), yaw)
    parts.add("box", "car", x - 0.1 * length * np.cos(yaw), y - 0.1 * length * np.sin(yaw),
              terrain.height(x, y) + 1.1, length * 0.55, width * 0.9, rng.uniform(0.45, 0.6), yaw)


def _street_segment(rng: np.random.Generator, parts: Parts, terrain: Terrain, axis: int, line: float,
                    s0: float, s1: float) -> None:
    """Both sides of one street between two crossings: curbs, trees, lights, signs, parked cars."""
    yaw = 0.0 if axis == 0 else np.pi / 2
    a, b = s0 + SIDEWALK_EDGE, s1 - SIDEWALK_EDGE
    for side in (-1.0, 1.0):
        def at(s: float, offset: float) -> tuple[float, float]:
            x, y = street_point(axis, line, s, side * offset)  # noqa: B023 - called in this iteration only
            return float(x), float(y)

        for s in np.arange(a, b, 5.0):  # curb stones in 5 m runs follow the relief
            x, y = at(min(s + 2.5, (s + b) / 2), ROAD_HALF_WIDTH + 0.15)
            parts.add("box", "curb", x, y, terrain.height(x, y) - 0.3, min(5.0, b - s), 0.3, 0.45, yaw)
        if rng.random() < 0.6:
            for s in np.arange(a + 4.0 + rng.uniform(0, 4), b - 4.0, rng.uniform(7.0, 13.0)):
                _tree(rng, parts, terrain, *at(s + rng.uniform(-1, 1), SIDEWALK_EDGE - 0.8))
        for s in np.arange(a + 5.0 + rng.uniform(0, 10), b - 5.0, rng.uniform(25.0, 35.0)):
            x, y = at(s, ROAD_HALF_WIDTH + 0.5)
            z, height = terrain.height(x, y) - 0.2, rng.uniform(6.0, 9.0)
            parts.add("cylinder", "pole", x, y, z, 0.12, 0.12, height)
            ax, ay = at(s, ROAD_HALF_WIDTH - 0.2)  # the lamp arm reaches over the road
            arm_yaw = yaw + np.pi / 2
            parts.add("box", "pole", ax, ay, z + height - 0.15, 1.6, 0.15, 0.15, arm_yaw)
        if rng.random() < 0.4:
            x, y = at(a + rng.uniform(2.0, 6.0), ROAD_HALF_WIDTH + 0.6)
            z = terrain.height(x, y) - 0.2
            parts.add("cylinder", "pole", x, y, z, 0.04, 0.04, 2.9)
            parts.add("box", "sign", x, y, z + 2.2, 0.05, 0.7, 0.7, yaw)  # facing the traffic
        if rng.random() < 0.7:
            for s in np.arange(a + 5.0, b - 5.0, 6.0):
                if rng.random() < 0.6:
                    x, y = at(s + rng.uniform(-0.5, 0.5), PARKING_OFFSET + rng.uniform(-0.2, 0.2))
                    _car(rng, parts, terrain, x, y, yaw + rng.uniform(-0.04, 0.04) + np.pi * rng.integers(2))
