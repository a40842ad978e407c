"""Helpers shared by the classical wrappers: config checks, range cropping and Open3D clouds.

Open3D is imported inside the functions that need it, so importing this module stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ConfigError

if TYPE_CHECKING:  # for annotations only; the real import happens at call time
    import open3d as o3d


def check_positive(config: Any, *names: str) -> None:
    """Raise ConfigError unless every named field of ``config`` is > 0."""
    for name in names:
        value = getattr(config, name)
        if not value > 0:
            raise ConfigError(f"{type(config).__qualname__}.{name} must be > 0, got {value!r}")


def check_non_negative(config: Any, *names: str) -> None:
    """Raise ConfigError unless every named field of ``config`` is >= 0."""
    for name in names:
        value = getattr(config, name)
        if not value >= 0:
            raise ConfigError(f"{type(config).__qualname__}.{name} must be >= 0, got {value!r}")


def check_fraction(config: Any, *names: str) -> None:
    """Raise ConfigError unless every named field of ``config`` lies in (0, 1]."""
    for name in names:
        value = getattr(config, name)
        if not 0 < value <= 1:
            raise ConfigError(f"{type(config).__qualname__}.{name} must be in (0, 1], got {value!r}")


def check_below(config: Any, low: str, high: str) -> None:
    """Raise ConfigError unless field ``low`` of ``config`` is below field ``high`` (a range's two ends)."""
    a, b = getattr(config, low), getattr(config, high)
    if not a < b:
        raise ConfigError(f"{type(config).__qualname__}.{low} ({a}) must be below {high} {b}")


def crop_range(points: np.ndarray, max_range: float) -> np.ndarray:
    """Keep the points (N, 3) within ``max_range`` metres of the sensor origin (all of them for ``0``).

    Returns:
        The kept points, (K, 3) float64 (what the native libraries take).
    """
    points = np.asarray(points, dtype=np.float64)
    if max_range <= 0:
        return points
    return points[np.einsum("ij,ij->i", points, points) <= max_range**2]


def limit_open3d_threads(threads: int) -> None:
    """Bound Open3D's TBB pool to ``threads`` (a process-wide setting, so every Open3D method sets it per call)."""
    import open3d as o3d

    o3d.utility.set_max_threads(threads)


def open3d_cloud(points: np.ndarray, voxel_size: float, max_range: float = 0.0) -> o3d.geometry.PointCloud:
    """Range-crop ``points`` (N, 3) and voxel-downsample them (voxel centroids) into an Open3D cloud."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(crop_range(points, max_range)))
    return cloud.voxel_down_sample(voxel_size)


def search_param(radius: float, max_nn: int) -> o3d.geometry.KDTreeSearchParamHybrid:
    """Open3D's hybrid neighbourhood: at most ``max_nn`` neighbours within ``radius`` metres."""
    import open3d as o3d

    return o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)


def estimate_normals(cloud: o3d.geometry.PointCloud, radius: float, max_nn: int) -> None:
    """Estimate normals in place, oriented towards the sensor origin.

    Orientation matters for FPFH (its angles are signed) and is harmless for point-to-plane ICP; LiDAR points are
    seen from the origin, so pointing normals at it makes the two clouds of a pair agree.
    """
    cloud.estimate_normals(search_param(radius, max_nn))
    cloud.orient_normals_towards_camera_location(np.zeros(3))

