"""Moving vehicles (in the lanes) and pedestrians (on the sidewalks), as functions of time.

Every agent moves at constant speed along one street and wraps around at the edge of the modelled box.
All vehicles of a lane share one speed, so they never drive through each other; agents that would enclose
the sensor are left out of that frame (the simulator has no traffic rules to keep them off the ego car).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .meshes import Mesh, instances, unit_box
from .scene import LANE_OFFSET, MATERIAL, SIDEWALK_EDGE, StreetGrid, Terrain, street_point

CAR, VAN, PEDESTRIAN = 0, 1, 2
TRIANGLES_PER_AGENT = 24  # two boxes each


@dataclass(frozen=True)
class Agents:
    """K agents, one per row of each array.

    Attributes:
        kind: (K,) CAR, VAN or PEDESTRIAN.
        axis: (K,) the axis of the agent's street (0: along x, 1: along y).
        line: (K,) the street's centre-line coordinate.
        offset: (K,) lateral offset from the centre line, to the left of the +axis direction.
        s0: (K,) position along the street at t = 0.
        velocity: (K,) signed speed along +axis, m/s.
        span: (K, 2) the stretch of street the agent wraps around in.
        size: (K, 3) length, width, height.
        terrain: the ground the agents stand on.
    """

    kind: np.ndarray
    axis: np.ndarray
    line: np.ndarray
    offset: np.ndarray
    s0: np.ndarray
    velocity: np.ndarray
    span: np.ndarray
    size: np.ndarray
    terrain: Terrain

    @classmethod
    def random(cls, rng: np.random.Generator, grid: StreetGrid, terrain: Terrain,
               extent: tuple[float, float, float, float]) -> Agents:
        rows: list[tuple] = []
        for axis in (0, 1):
            lo, hi = (extent[0], extent[1]) if axis == 0 else (extent[2], extent[3])
            across = (extent[2], extent[3]) if axis == 0 else (extent[0], extent[1])
            length = hi - lo
            for line in grid.lines(axis):
                if not across[0] < line < across[1]:
                    continue
                for direction in (1.0, -1.0):
                    n, speed = rng.poisson(length / 70.0), rng.uniform(6.0, 13.0)
                    for s in lo + (np.arange(n) + rng.uniform(0.0, 0.5, n)) * length / max(n, 1):
                        van = rng.random() < 0.15
                        size = (rng.uniform(5.0, 7.0), 2.1, rng.uniform(2.2, 2.9)) if van else \
                            (rng.uniform(3.9, 4.9), rng.uniform(1.7, 1.95), 1.5)
                        rows.append((VAN if van else CAR, axis, line, -LANE_OFFSET * direction, s,
                                     speed * direction, lo, hi, *size))
                for side in (1.0, -1.0):
                    for s in rng.uniform(lo, hi, rng.poisson(length / 30.0)):
                        velocity = rng.uniform(0.8, 1.8) * rng.choice([-1.0, 1.0])
                        rows.append((PEDESTRIAN, axis, line, side * (SIDEWALK_EDGE - rng.uniform(1.2, 2.0)), s, velocity, lo, hi,
                                     0.3, 0.5, rng.uniform(1.55, 1.9)))
        a = np.array(rows, dtype=np.float64).reshape(-1, 11)
        return cls(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6:8],
                   a[:, 8:11], terrain)

    def __len__(self) -> int:
        return len(self.kind)

    def poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) xy positions and (K,) headings at time ``t`` seconds."""
        lo, hi = self.span[:, 0], self.span[:, 1]
        s = lo + np.mod(self.s0 + self.velocity * t - lo, hi - lo)
        xy = np.where((self.axis == 0)[:, None], street_point(0, self.line, s, self.offset),
                      street_point(1, self.line, s, self.offset))
        yaw = np.where(self.axis == 0, 0.0, np.pi / 2) + np.where(self.velocity < 0, np.pi, 0.0)
        return xy, yaw

    def transforms(self, t: float) -> np.ndarray:
        """(K, 4, 4) world <- agent transforms at time ``t`` (x forward, z up, origin on the ground)."""
        xy, yaw = self.poses(t)
        T = np.tile(np.eye(4), (len(self), 1, 1))
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
        T[:, :2, 3], T[:, 2, 3] = xy, self.terrain.height(xy[:, 0], xy[:, 1])
        return T

    def meshes(self, t: float, sensor_xy: np.ndarray, reach: float) -> tuple[dict[int, Mesh], dict[int, np.ndarray]]:
        """The agents within ``reach`` of the sensor at time ``t``.

        Returns:
            material id -> mesh, and material id -> (T,) agent index of each triangle.
        """
        xy, yaw = self.poses(t)
        d = np.linalg.norm(xy - np.asarray(sensor_xy)[:2], axis=1)
        keep = (d < reach + 10.0) & (d > self.size[:, 0] / 2 + np.where(self.kind == PEDESTRIAN, 0.8, 1.5))
        meshes, owners = {}, {}
        for material, kinds in ((MATERIAL["moving-car"], (CAR, VAN)), (MATERIAL["pedestrian"], (PEDESTRIAN,))):
            idx = np.flatnonzero(keep & np.isin(self.kind, kinds))
            if len(idx):
                meshes[material] = self._boxes(idx, xy[idx], yaw[idx])
                owners[material] = np.repeat(idx, TRIANGLES_PER_AGENT)
        return meshes, owners

    def _boxes(self, idx: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> Mesh:
        """Two boxes per agent: body and cabin, cargo box and cab, or body and head."""
        L, W, H = self.size[idx].T
        kind = self.kind[idx]
        car, van = kind == CAR, kind == VAN
        zero = np.zeros_like(L)
        # Per box: forward shift, length, width, bottom, height (in the agent frame).
        first = np.where(car, [zero, L, W, zero + 0.3, zero + 0.8],
                         np.where(van, [-0.125 * L, 0.75 * L, W, zero + 0.35, H - 0.35],
                                  [zero, L, W, zero, 0.82 * H]))
        second = np.where(car, [-0.1 * L, 0.55 * L, 0.9 * W, zero + 1.1, H - 1.1],
                          np.where(van, [0.375 * L, 0.25 * L, W, zero + 0.35, 0.7 * H],
                                   [zero, 0.22 + zero, 0.2 + zero, 0.82 * H, 0.18 * H]))
        ground = self.terrain.height(xy[:, 0], xy[:, 1]) - 0.05
        boxes = np.stack([first, second], axis=2).reshape(5, -1)  # agent-major: body, then second box
        yaw2, xy2, ground2 = np.repeat(yaw, 2), np.repeat(xy, 2, axis=0), np.repeat(ground, 2)
        shift, length, width, bottom, height = boxes
        anchors = np.c_[xy2 + shift[:, None] * np.c_[np.cos(yaw2), np.sin(yaw2)], ground2 + bottom]
        return instances(unit_box(), anchors, np.c_[length, width, height], yaw2)
