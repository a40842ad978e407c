"""The voxel pyramid and its neighbourhoods, computed on the CPU with scipy's KD-tree and cached per scan.

Level s (0-based here, the paper's stage s + 1) holds the voxel centroids of level s - 1 at voxel edge
``voxel_size * 2**s``. Neighbour tables follow KPConv's convention: a fixed number of columns, padded with the
index ``N`` of the support level (a "shadow" point that the network treats as absent).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ...errors import DataError


@dataclass(frozen=True)
class PyramidParams:
    """What the pyramid depends on (a hashable cache key)."""

    voxel_size: float
    num_stages: int
    max_points: int
    max_neighbors: int
    kpconv_radius: float
    fine_stage: int
    patch_radius: float
    patch_points: int
    window_voxel: float

    @classmethod
    def from_config(cls, config) -> PyramidParams:
        return cls(config.voxel_size, config.num_stages, config.max_points, config.max_neighbors,
                   config.kpconv_radius, config.fine_stage, config.patch_radius, config.patch_points,
                   config.window_voxel)


@dataclass
class Pyramid:
    """One scan, prepared for the network. ``S`` levels; level ``fine = fine_stage - 1`` holds the points of the
    point-level matching, the last level the patch centres.

    Attributes:
        points: S arrays (N_s, 3) float32, the voxel centroids of each level.
        neighbors: S arrays (N_s, H) int64 into ``points[s]`` (padding N_s): the KPConv neighbourhoods.
        subsampling: S - 1 arrays (N_{s+1}, H) int64 into ``points[s]`` (padding N_s): strided neighbourhoods.
        upsampling: S - 1 arrays (N_s, 1) int64 into ``points[s+1]``: the nearest coarser point.
        patch_points: (P, n) int64 into ``points[fine]`` (padding N_fine): the points of each patch, nearest first.
        windows: (W, 3) float32 window centres.
        window_of_patch: (P,) int64, the window whose voxel holds each patch centre.
        input_points: points at the first voxelisation before the budget.
        subsampled: whether the point budget thinned the first level.
    """

    points: list[np.ndarray]
    neighbors: list[np.ndarray]
    subsampling: list[np.ndarray]
    upsampling: list[np.ndarray]
    patch_points: np.ndarray
    windows: np.ndarray
    window_of_patch: np.ndarray
    input_points: int
    subsampled: bool

    @property
    def patches(self) -> np.ndarray:
        """(P, 3) patch centres (the last level)."""
        return self.points[-1]


def frame_origin(points: np.ndarray, mode: str) -> np.ndarray:
    """Where the network's coordinates of a cloud (N, 3) start: ``sensor`` (0) or ``centroid`` (its mean).

    The network sees ``points - origin``; an estimate T_net between two such frames maps back as
    ``T = Trans(o_target) @ T_net @ Trans(-o_source)`` (and a ground truth the other way round for training).
    """
    return points.astype(np.float64).mean(axis=0) if mode == "centroid" else np.zeros(3)


def voxel_downsample(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel centroids of ``points`` (N, 3), in the order of their sorted voxel keys.

    Returns:
        centroids (M, 3) float64 and, for each input point, the index (N,) of its voxel.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    codes = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse = np.unique(codes, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse).astype(np.float64)
    centroids = np.stack([np.bincount(inverse, weights=points[:, a]) for a in range(3)], axis=1) / counts[:, None]
    return centroids, inverse


def budget_subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` of ``points`` (N, 3): a uniform stride over the (voxel-key-sorted) order.

    Deterministic and spread over the whole scan; the identity when the cloud is within budget.
    """
    if len(points) <= max_points:
        return points
    keep = np.unique(np.linspace(0, len(points) - 1, max_points).round().astype(np.int64))
    return points[keep]


def neighbor_table(queries: np.ndarray, supports: np.ndarray, radius: float, limit: int) -> np.ndarray:
    """The ``limit`` nearest supports within ``radius`` of each query, padded with ``len(supports)``.

    Returns:
        (Q, limit) int64 indices, nearest first.
    """
    from scipy.spatial import cKDTree

    k = min(limit, len(supports))
    _, idx = cKDTree(supports).query(queries, k=k, distance_upper_bound=radius)
    idx = np.asarray(idx, dtype=np.int64).reshape(len(queries), k)
    if k < limit:
        idx = np.concatenate([idx, np.full((len(queries), limit - k), len(supports), np.int64)], axis=1)
    return idx


def build_pyramid(points: np.ndarray, params: PyramidParams) -> Pyramid:
    """Prepare one scan (N, 3) for the network (uncached; see :func:`cached_pyramid`)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise DataError(f"PosDiffNet needs a non-empty (N, 3) cloud, got shape {points.shape}")
    first, _ = voxel_downsample(points, params.voxel_size)
    levels = [budget_subsample(first, params.max_points)]
    for s in range(1, params.num_stages):
        levels.append(voxel_downsample(levels[-1], params.voxel_size * 2**s)[0])
    radii = [params.kpconv_radius * params.voxel_size * 2**s for s in range(params.num_stages)]
    neighbors = [neighbor_table(p, p, r, params.max_neighbors) for p, r in zip(levels, radii)]
    subsampling = [neighbor_table(levels[s + 1], levels[s], radii[s], params.max_neighbors)
                   for s in range(params.num_stages - 1)]
    upsampling = [neighbor_table(levels[s], levels[s + 1], np.inf, 1) for s in range(params.num_stages - 1)]
    fine = levels[params.fine_stage - 1]
    patch_points = neighbor_table(levels[-1], fine, params.patch_radius, params.patch_points)
    windows, window_of_patch = voxel_downsample(levels[-1], params.window_voxel)
    return Pyramid(
        points=[p.astype(np.float32) for p in levels], neighbors=neighbors, subsampling=subsampling,
        upsampling=upsampling, patch_points=patch_points, windows=windows.astype(np.float32),
        window_of_patch=window_of_patch.astype(np.int64), input_points=len(first),
        subsampled=len(levels[0]) < len(first),
    )


class PyramidCache:
    """A small LRU of pyramids keyed by the scan's bytes: in consecutive pairs every scan is used twice."""

    def __init__(self, size: int = 8):
        self.size = size
        self._items: OrderedDict[tuple, Pyramid] = OrderedDict()
        self.hits = 0

    def get(self, points: np.ndarray, params: PyramidParams) -> Pyramid:
        points = np.ascontiguousarray(points)
        key = (hashlib.blake2b(points.tobytes(), digest_size=16).hexdigest(), points.shape, str(points.dtype), params)
        if key in self._items:
            self._items.move_to_end(key)
            self.hits += 1
            return self._items[key]
        pyramid = build_pyramid(points, params)
        self._items[key] = pyramid
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return pyramid
