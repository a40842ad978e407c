"""Pair protocols: which frames of a sequence make pairs. They work from poses alone (no scan is read)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se3
from ..errors import ConfigError


@dataclass(frozen=True)
class ConsecutiveParams:
    """stride: frames between source and target (1 = adjacent, the PosDiffNet protocol);
    every: step between consecutive pairs' first frames; start / stop: frame index range (stop -1 = to the end)."""

    stride: int = 1
    every: int = 1
    start: int = 0
    stop: int = -1

    def __post_init__(self) -> None:
        if self.stride < 1 or self.every < 1:
            raise ConfigError(f"consecutive protocol: stride and every must be >= 1, got {self.stride}, {self.every}")
        if self.start < 0:
            raise ConfigError(f"consecutive protocol: start must be >= 0, got {self.start}")


@dataclass(frozen=True)
class DistanceParams:
    """The 10 m protocol (FCGF / Predator / GeoTransformer): from the current frame take the first frame within
    ``window`` frames whose position is more than ``min_dist_m`` away, step back one frame (as the reference
    implementation does), record the pair and continue from there."""

    min_dist_m: float = 10.0
    window: int = 100
    step_back: bool = True

    def __post_init__(self) -> None:
        if self.min_dist_m <= 0 or self.window < 1:
            raise ConfigError(f"distance protocol: min_dist_m must be > 0 and window >= 1, got {self}")


def consecutive(frames: list[int], poses: np.ndarray, p: ConsecutiveParams) -> list[tuple[int, int]]:
    """Index pairs (i, j) into ``frames``: j = i + stride where the frame numbers are also stride apart."""
    stop = len(frames) if p.stop < 0 else min(p.stop, len(frames))
    index = {f: k for k, f in enumerate(frames)}
    out = []
    for a in range(p.start, stop, p.every):
        b = index.get(frames[a] + p.stride)
        if b is not None and b < stop:
            out.append((a, b))
    return out


def distance(frames: list[int], poses: np.ndarray, p: DistanceParams) -> list[tuple[int, int]]:
    """Index pairs of the 10 m walk over positions ``poses[:, :3, 3]``, as FCGF's KITTI loader walks it:
    search frames [i, i + window) for the first one more than ``min_dist_m`` from frame i; none found -> move
    on to i + 1; found at k -> record (i, k - 1) (the step back) and continue from k (= (k - 1) + 1)."""
    positions = poses[:, :3, 3]
    out, i = [], 0
    while i < len(frames):
        window = positions[i:i + p.window]
        far = np.nonzero(np.linalg.norm(window - positions[i], axis=1) > p.min_dist_m)[0]
        if far.size == 0:
            i += 1
            continue
        j = i + int(far[0]) - (1 if p.step_back else 0)
        if j > i:
            out.append((i, j))
        i = j + 1
    return out


PROTOCOLS = {
    "consecutive": (ConsecutiveParams, consecutive, "frames (i, i + stride)"),
    "distance": (DistanceParams, distance, "pairs at least min_dist_m apart (the 10 m protocol)"),
}


def relative(poses: np.ndarray, i: int, j: int) -> np.ndarray:
    """Ground truth of pair (i, j): maps scan j into the frame of scan i."""
    return se3.inv(poses[i]) @ poses[j]
