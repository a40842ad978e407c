"""The simulated world: materials, terrain relief, the street grid, and the scene that puts them together.

Everything is a pure function of a seed. A scene is built in a box around the ego trajectory (the trajectory
is planned on the street grid first, see :mod:`.trajectory`); each block and each street segment draws from
its own generator, keyed by its grid index, so the content of a place does not depend on the box's size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .meshes import Mesh

if TYPE_CHECKING:
    from .agents import Agents


@dataclass(frozen=True)
class Material:
    """A surface kind: its LiDAR reflectivity (0..1) and its SemanticKITTI label id."""

    name: str
    reflectivity: float
    label: int


MATERIALS: tuple[Material, ...] = (
    Material("terrain", 0.30, 72),
    Material("road", 0.12, 40),
    Material("sidewalk", 0.38, 48),
    Material("parking", 0.16, 44),
    Material("curb", 0.45, 49),
    Material("concrete", 0.50, 50),
    Material("brick", 0.30, 50),
    Material("plaster", 0.62, 50),
    Material("glass", 0.07, 50),
    Material("trunk", 0.25, 71),
    Material("foliage", 0.42, 70),
    Material("pole", 0.55, 80),
    Material("sign", 0.95, 81),
    Material("car", 0.45, 10),
    Material("moving-car", 0.45, 252),
    Material("pedestrian", 0.30, 254),
)
MATERIAL = {m.name: i for i, m in enumerate(MATERIALS)}
REFLECTIVITY = np.array([m.reflectivity for m in MATERIALS], dtype=np.float32)
LABEL = np.array([m.label for m in MATERIALS], dtype=np.uint32)

# Cross-section of every street, in metres from its centre line (right-hand traffic): a residential street as in
# KITTI's drives, two lanes with cars parked at the kerbs (wide boulevards left the scans mostly ground, their
# walls and parked cars too far away to be distinctive).
ROAD_HALF_WIDTH = 6.0
SIDEWALK_EDGE = 8.5
LANE_OFFSET = 1.9
PARKING_OFFSET = 5.0


@dataclass(frozen=True)
class Terrain:
    """Gentle relief: a sum of long plane waves, ``h(x, y) = sum a sin(kx x + ky y + phase)``.

    Attributes:
        waves: (K, 4) rows of (kx, ky, phase, amplitude), wave numbers in rad/m.
    """

    waves: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, waves: int = 4) -> Terrain:
        wavelength = rng.uniform(150.0, 500.0, waves)
        heading = rng.uniform(0.0, np.pi, waves)
        k = 2 * np.pi / wavelength
        # Amplitudes shrink with wavelength so that slopes stay below ~4 %, as on city streets.
        amplitude = rng.uniform(0.2, 0.6, waves) * wavelength / 300.0
        return cls(np.stack([k * np.cos(heading), k * np.sin(heading), rng.uniform(0, 2 * np.pi, waves), amplitude], 1))

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        kx, ky, phase, a = (self.waves[:, i].reshape((-1,) + (1,) * np.ndim(x)) for i in range(4))
        return (a * np.sin(kx * x + ky * y + phase)).sum(axis=0)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kx, ky, phase, a = (self.waves[:, i].reshape((-1,) + (1,) * np.ndim(x)) for i in range(4))
        c = a * np.cos(kx * x + ky * y + phase)
        return (c * kx).sum(axis=0), (c * ky).sum(axis=0)


@dataclass(frozen=True)
class StreetGrid:
    """A Manhattan grid: streets along y at ``x = xs[i]`` and streets along x at ``y = ys[j]``."""

    xs: np.ndarray
    ys: np.ndarray

    @classmethod
    def random(cls, rng: np.random.Generator, half_extent: float) -> StreetGrid:
        def lines() -> np.ndarray:
            out = [-half_extent - rng.uniform(0.0, 100.0)]
            while out[-1] < half_extent:
                out.append(out[-1] + rng.uniform(60.0, 110.0))
            return np.array(out)

        return cls(lines(), lines())

    def lines(self, axis: int) -> np.ndarray:
        """Centre-line coordinates of the streets that run along ``axis`` (0: along x, so their y values)."""
        return self.ys if axis == 0 else self.xs

    def crossings(self, axis: int) -> np.ndarray:
        """Where the cross streets meet a street running along ``axis`` (coordinates along that axis)."""
        return self.xs if axis == 0 else self.ys


def street_point(axis: int, line: float, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(..., 2) world xy of the point ``s`` along a street on ``axis`` and ``offset`` to its left (+) side."""
    s, offset = np.broadcast_arrays(np.asarray(s, dtype=np.float64), np.asarray(offset, dtype=np.float64))
    # A street along x has its left at +y; a street along y has its left at -x.
    return np.stack([s, line + offset], -1) if axis == 0 else np.stack([line - offset, s], -1)


@dataclass
class Scene:
    """The static world (meshes per material) and, optionally, the agents that move through it.

    Attributes:
        terrain: the ground relief.
        grid: the street grid.
        extent: (xmin, xmax, ymin, ymax) of the modelled box.
        static: material id -> merged mesh.
        agents: the moving vehicles and pedestrians, or None for a static world.
    """

    terrain: Terrain
    grid: StreetGrid
    extent: tuple[float, float, float, float]
    static: dict[int, Mesh]
    agents: Agents | None = None

    def triangle_count(self) -> int:
        return int(sum(len(T) for _, T in self.static.values()))
