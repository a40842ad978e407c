"""The ego drive: a route along the street grid's lanes, turning at crossings, and a speed profile over it.

The route is a dense 2-D polyline (straight lane segments joined by quarter-circle turns); the car slows
down for turns and otherwise follows a smooth random cruise speed, so consecutive frames are 0.4 to 1.2 m
apart at 10 Hz. Heights, pitch and roll follow the terrain under the car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import LANE_OFFSET, StreetGrid, Terrain

MIN_SPEED, MAX_SPEED, TURN_SPEED = 4.0, 12.0, 4.5  # m/s
TURN_RADIUS = {1: 11.0, -1: 7.0}  # left, right: the right turn hugs the near corner
SAMPLE_M = 0.05


@dataclass(frozen=True)
class Trajectory:
    """Per frame: world <- LiDAR poses (F, 4, 4) float64 and speeds (F,) in m/s."""

    poses: np.ndarray
    speeds: np.ndarray


def _left(h: np.ndarray) -> np.ndarray:
    return np.array([-h[1], h[0]])


def plan_route(grid: StreetGrid, length: float, rng: np.random.Generator,
               bound: float) -> tuple[np.ndarray, np.ndarray]:
    """A lane route at least ``length`` m long whose crossings stay within ``bound`` m (per axis) of the origin.

    Returns:
        (P, 3) samples of (x, y, heading) about SAMPLE_M apart, and (P,) True where the route turns.
    """
    j = int(np.argmin(np.abs(grid.ys)))
    i = int(np.searchsorted(grid.xs, 0.0)) - 1
    heading = np.array([1.0, 0.0]) if rng.random() < 0.5 else np.array([-1.0, 0.0])
    pos = np.array([(grid.xs[i] + grid.xs[i + 1]) / 2, grid.ys[j]]) - LANE_OFFSET * _left(heading)
    pieces, turning, total = [], [], 0.0
    while total < length:
        axis = 0 if heading[0] != 0 else 1
        along = float(heading[axis])
        cross = grid.crossings(axis)
        ahead = cross[(cross - pos[axis]) * along > 12.0]
        centre_s = ahead[np.argmin(np.abs(ahead - pos[axis]))] if len(ahead) else None
        options = []
        for turn in (0, 1, -1):  # straight, left, right
            new = heading if turn == 0 else turn * _left(heading)
            nxt = _next_crossing(grid, pos, heading, centre_s, new)
            if centre_s is not None and nxt is not None and np.all(np.abs(nxt) <= bound):
                options.append((turn, new))
        if not options:
            raise RuntimeError("no way on at a crossing")  # cannot happen while the grid reaches past the bound
        weights = np.array([0.5 if turn == 0 else 0.25 for turn, _ in options])
        turn, new = options[rng.choice(len(options), p=weights / weights.sum())]
        centre = pos.copy()
        centre[axis] = centre_s
        centre[1 - axis] = pos[1 - axis] + LANE_OFFSET * _left(heading)[1 - axis]  # back onto the centre line
        if turn == 0:
            end = centre + heading * 12.0 - LANE_OFFSET * _left(heading)
            step = [(_straight(pos, end, heading), False)]
        else:
            corner = centre - LANE_OFFSET * _left(heading) - LANE_OFFSET * _left(new)
            r = TURN_RADIUS[turn]
            start, end = corner - r * heading, corner + r * new
            step = [(_straight(pos, start, heading), False), (_arc(start, heading, turn, r), True)]
        for piece, is_turn in step:
            pieces.append(piece)
            turning.append(np.full(len(piece), is_turn))
            total += len(piece) * SAMPLE_M
        pos, heading = end, new
    return np.concatenate(pieces), np.concatenate(turning)


def _next_crossing(grid: StreetGrid, pos: np.ndarray, heading: np.ndarray, centre_s: float | None,
                   new: np.ndarray) -> np.ndarray | None:
    """The crossing after the one ahead, on the road taken with heading ``new`` (None past the grid's end)."""
    if centre_s is None:
        return None
    axis = 0 if heading[0] != 0 else 1
    here = pos.copy()
    here[axis] = centre_s
    new_axis = 0 if new[0] != 0 else 1
    cross = grid.crossings(new_axis)
    ahead = cross[(cross - here[new_axis]) * new[new_axis] > 20.0]
    if not len(ahead):
        return None
    out = here.copy()
    out[new_axis] = ahead[np.argmin(np.abs(ahead - here[new_axis]))]
    return out


def _straight(a: np.ndarray, b: np.ndarray, heading: np.ndarray) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / SAMPLE_M)))
    xy = a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a)
    return np.c_[xy, np.full(n, np.arctan2(heading[1], heading[0]))]


def _arc(start: np.ndarray, heading: np.ndarray, turn: int, r: float) -> np.ndarray:
    centre = start + turn * r * _left(heading)
    a0 = np.arctan2(start[1] - centre[1], start[0] - centre[0])
    n = int(np.ceil(r * np.pi / 2 / SAMPLE_M))
    a = a0 + turn * np.linspace(0.0, np.pi / 2, n, endpoint=False)
    return np.c_[centre[0] + r * np.cos(a), centre[1] + r * np.sin(a),
                 np.arctan2(heading[1], heading[0]) + (a - a0)]


def drive(grid: StreetGrid, terrain: Terrain, frames: int, rng: np.random.Generator, bound: float,
          dt: float = 0.1, mount_height: float = 1.73) -> Trajectory:
    """Drive ``frames`` frames ``dt`` apart along a random route; the LiDAR sits ``mount_height`` above ground."""
    route, turning = plan_route(grid, frames * MAX_SPEED * dt + 30.0, rng, bound)
    s_route = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(route[:, :2], axis=0), axis=1))]
    # Distance to the nearest turn, so the car brakes (and accelerates) at a comfortable 1.5 m/s^2.
    turn_s = s_route[turning]
    gap = np.full(len(s_route), np.inf)
    if len(turn_s):
        k = np.searchsorted(turn_s, s_route)
        gap = np.minimum(np.abs(turn_s[np.minimum(k, len(turn_s) - 1)] - s_route),
                         np.abs(s_route - turn_s[np.maximum(k - 1, 0)]))
    limit = np.sqrt(TURN_SPEED ** 2 + 2 * 1.5 * gap)
    period, phase = rng.uniform([15.0, 5.0], [35.0, 12.0]), rng.uniform(0, 2 * np.pi, 2)
    mean = rng.uniform(5.5, 8.5)  # KITTI 00-10: median 9.4 m/s, half of the frames 7-11.6 m/s
    t = np.arange(frames) * dt
    waves = np.sin(2 * np.pi * t[:, None] / period + phase)
    cruise = mean + waves @ np.array([2.5, 1.0])
    s, speeds = np.zeros(frames), np.zeros(frames)
    for f in range(frames):
        v = min(cruise[f], float(np.interp(s[f], s_route, limit)))
        if f:
            v = min(v, speeds[f - 1] + 2.5 * dt)  # no jumps in speed
        speeds[f] = np.clip(v, MIN_SPEED, MAX_SPEED)
        if f + 1 < frames:
            s[f + 1] = s[f] + speeds[f] * dt
    x, y = np.interp(s, s_route, route[:, 0]), np.interp(s, s_route, route[:, 1])
    yaw = np.interp(s, s_route, np.unwrap(route[:, 2]))
    # A driver wanders in the lane (and the suspension pitches and rolls): without it a straight street is driven
    # on a ruler, consecutive frames turn by 0.01 deg where KITTI's turn 0.15-0.7 deg.
    amp, wave, phase = rng.uniform([0.3, 0.04], [0.7, 0.1]), rng.uniform([40.0, 15.0], [90.0, 30.0]), \
        rng.uniform(0, 2 * np.pi, 2)
    arg = 2 * np.pi * s[:, None] / wave + phase
    lateral, slope = (amp * np.sin(arg)).sum(1), (amp * 2 * np.pi / wave * np.cos(arg)).sum(1)
    x, y, yaw = x - lateral * np.sin(yaw), y + lateral * np.cos(yaw), yaw + np.arctan(slope)
    period, phase = rng.uniform(0.5, 2.0, (2, 2)), rng.uniform(0, 2 * np.pi, (2, 2))
    amp = np.radians(rng.uniform(0.1, 0.35, (2, 2)))  # KITTI's poses: pitch and roll change ~0.1 deg a frame
    sway = (amp[None] * np.sin(2 * np.pi * t[:, None, None] / period[None] + phase[None])).sum(2)  # (F, 2)
    return Trajectory(_lidar_poses(terrain, x, y, yaw, mount_height, sway[:, 0], sway[:, 1]), speeds)


def _lidar_poses(terrain: Terrain, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, mount: float,
                 pitch_sway: np.ndarray | float = 0.0, roll_sway: np.ndarray | float = 0.0) -> np.ndarray:
    """World <- LiDAR: heading ``yaw``, pitched and rolled with the ground slope (plus the suspension's sway,
    radians), ``mount`` above the ground."""
    gx, gy = terrain.gradient(x, y)
    c, s = np.cos(yaw), np.sin(yaw)
    pitch = -np.arctan(gx * c + gy * s) + pitch_sway  # nose up on an upward slope (rotation about y: x to -z)
    roll = np.arctan(-gx * s + gy * c) + roll_sway
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    R = np.zeros((len(x), 3, 3))
    # R = Rz(yaw) @ Ry(pitch) @ Rx(roll), written out for all frames at once.
    R[:, 0] = np.stack([c * cp, c * sp * sr - s * cr, c * sp * cr + s * sr], -1)
    R[:, 1] = np.stack([s * cp, s * sp * sr + c * cr, s * sp * cr - c * sr], -1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], -1)
    T = np.tile(np.eye(4), (len(x), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.c_[x, y, terrain.height(x, y)] + mount * R[:, :, 2]
    return T
