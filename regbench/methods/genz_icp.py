"""GenZ-ICP (Lee, Lim and Han, RA-L 2025) used pairwise, as ``kiss-icp`` is.

GenZ-ICP is an odometry pipeline built on KISS-ICP's: a voxel map, an adaptive voxel size that aims at a number of
keypoints, and a registration that weights point-to-plane against point-to-point residuals by how planar each
neighbourhood is, which keeps it well posed in corridors and other degenerate scenes. A benchmark pair has no
history, so this adapter runs the package's own pipeline (``genz_icp.genz_icp.GenZICP``) fresh for every pair:
the target as its first frame (which becomes the map, at the identity), then the source as its second frame,
registered from the identity with the threshold it uses before it has seen any motion. The second frame's pose
is the transform from the source into the target. Nothing carries over between pairs.

The package's config is a pydantic settings object that also reads ``GENZ_ICP_*`` environment variables; it is
built here from this dataclass only, so that no environment leaks into a benchmark run.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..core import Estimate
from ._common import check_below, check_fraction, check_non_negative, check_positive
from .base import Method


@dataclass(frozen=True)
class GenZIcpConfig:
    """GenZ-ICP's options; the defaults are the package's KITTI preset (``config/pretuned/kitti.yaml``).

    Attributes:
        max_range: points farther than this (m) from the sensor are dropped.
        min_range: points nearer than this (m) are dropped.
        voxel_size: map voxel edge (m); the keypoint voxel adapts around it to reach ``desired_num_voxelized_points``.
        desired_num_voxelized_points: keypoints per scan the adaptive voxel size aims at.
        planarity_threshold: neighbourhoods flatter than this count as planes (point-to-plane residuals).
        max_points_per_voxel: map points kept per voxel.
        map_cleanup_radius: map points farther than this (m) from the current pose are dropped.
        initial_threshold: correspondence threshold (m) before any motion is known (always, pairwise).
        min_motion_th: motion (m) below which the adaptive threshold is not updated.
        max_num_iterations: iteration cap of the registration.
        convergence_criterion: stop when an update's norm falls below this.
    """

    max_range: float = 100.0
    min_range: float = 5.0
    voxel_size: float = 0.6
    desired_num_voxelized_points: int = 3000
    planarity_threshold: float = 0.18
    max_points_per_voxel: int = 3
    map_cleanup_radius: float = 100.0
    initial_threshold: float = 2.0
    min_motion_th: float = 0.1
    max_num_iterations: int = 100
    convergence_criterion: float = 1e-4

    def __post_init__(self) -> None:
        check_positive(self, "max_range", "voxel_size", "desired_num_voxelized_points", "max_points_per_voxel",
                       "map_cleanup_radius", "initial_threshold", "max_num_iterations")
        check_non_negative(self, "min_range", "min_motion_th", "convergence_criterion")
        check_fraction(self, "planarity_threshold")
        check_below(self, "min_range", "max_range")


class GenZICP(Method):
    name = "genz-icp"
    libraries = ("genz_icp.genz_icp",)
    description = "GenZ-ICP (RA-L 2025), pairwise: the source as the second frame of a fresh pipeline on the target."
    Config = GenZIcpConfig

    def _pipeline_config(self) -> SimpleNamespace:
        cfg = self.config
        return SimpleNamespace(
            data=SimpleNamespace(max_range=cfg.max_range, min_range=cfg.min_range, deskew=False),
            mapping=SimpleNamespace(
                voxel_size=cfg.voxel_size, map_cleanup_radius=cfg.map_cleanup_radius,
                desired_num_voxelized_points=cfg.desired_num_voxelized_points,
                planarity_threshold=cfg.planarity_threshold, max_points_per_voxel=cfg.max_points_per_voxel,
            ),
            registration=SimpleNamespace(max_num_iterations=cfg.max_num_iterations,
                                         convergence_criterion=cfg.convergence_criterion),
            adaptive_threshold=SimpleNamespace(initial_threshold=cfg.initial_threshold,
                                               min_motion_th=cfg.min_motion_th),
        )

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        from genz_icp.genz_icp import GenZICP as Pipeline

        pipeline = Pipeline(self._pipeline_config())
        no_time = np.zeros(0)
        pipeline.register_frame(np.asarray(target, dtype=np.float64), no_time)
        non_planar, planar = pipeline.register_frame(np.asarray(source, dtype=np.float64), no_time)
        info = {"planar_points": len(planar), "non_planar_points": len(non_planar)}
        return Estimate(np.array(pipeline.last_pose, dtype=np.float64), info)
