"""KISS-ICP's registration step, used pairwise.

KISS-ICP is an odometry pipeline: it keeps a local voxel map, a constant-velocity prediction and an adaptive
threshold across frames. A benchmark pair has no history, so this adapter runs one step of that pipeline from
scratch on every call: the target alone becomes the local map, the source is registered to it from the identity,
and the correspondence threshold is the one KISS-ICP uses before it has seen any motion (``initial_threshold``).
Nothing carries over between pairs. The pieces are kiss_icp's own classes, built from this config directly
rather than through ``KISSConfig`` (a pydantic settings object that would also read ``KISS_ICP_*`` environment
variables into a benchmark run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import Estimate
from ._common import check_below, check_non_negative, check_positive
from .base import Method


@dataclass(frozen=True)
class KissIcpConfig:
    """Options of the pairwise KISS-ICP step (defaults are kiss_icp's own for outdoor LiDAR).

    Attributes:
        voxel_size: map voxel edge (m); kiss_icp derives it as ``max_range / 100`` when unset, i.e. 1.0 m for
            100 m. The map keeps the target downsampled at half of it, the source is registered downsampled at
            1.5 times it.
        max_range: points farther than this (m) from the sensor are dropped.
        min_range: points nearer than this (m) are dropped (the ego vehicle, for instance).
        max_points_per_voxel: map points kept per voxel.
        initial_threshold: KISS-ICP's sigma (m) before any motion is known; correspondences are searched within
            3 sigma and weighted by a Geman-McClure kernel of scale sigma.
        max_iterations: iteration cap of the ICP.
        convergence_criterion: stop when an update's norm falls below this.
    """

    voxel_size: float = 1.0
    max_range: float = 100.0
    min_range: float = 0.0
    max_points_per_voxel: int = 20
    initial_threshold: float = 2.0
    max_iterations: int = 500
    convergence_criterion: float = 1e-4

    def __post_init__(self) -> None:
        check_positive(self, "voxel_size", "max_range", "max_points_per_voxel", "initial_threshold", "max_iterations")
        check_non_negative(self, "min_range", "convergence_criterion")
        check_below(self, "min_range", "max_range")


class KissICP(Method):
    name = "kiss-icp"
    libraries = ("kiss_icp.mapping", "kiss_icp.registration")
    description = "KISS-ICP's registration step, pairwise: source to a fresh voxel map of the target (local)."
    Config = KissIcpConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        from kiss_icp.mapping import VoxelHashMap
        from kiss_icp.preprocess import Preprocessor
        from kiss_icp.registration import Registration
        from kiss_icp.voxelization import voxel_down_sample

        cfg = self.config
        # Scans come already motion-compensated (or not) from the dataset; with no velocity estimate, deskewing
        # would be a no-op anyway.
        preprocessor = Preprocessor(cfg.max_range, cfg.min_range, False, self.threads)
        no_time, no_motion = np.zeros(0), np.eye(4)
        target_points = preprocessor.preprocess(np.asarray(target, dtype=np.float64), no_time, no_motion)
        source_points = preprocessor.preprocess(np.asarray(source, dtype=np.float64), no_time, no_motion)

        # The same two voxel sizes KissICP.voxelize uses: a fine one for the map, a coarse one to register.
        local_map = VoxelHashMap(cfg.voxel_size, cfg.max_range, cfg.max_points_per_voxel)
        local_map.add_points(voxel_down_sample(target_points, cfg.voxel_size * 0.5))
        keypoints = voxel_down_sample(voxel_down_sample(source_points, cfg.voxel_size * 0.5), cfg.voxel_size * 1.5)

        registration = Registration(cfg.max_iterations, cfg.convergence_criterion, self.threads)
        sigma = cfg.initial_threshold
        T = registration.align_points_to_map(
            points=keypoints,
            voxel_map=local_map,
            initial_guess=np.eye(4),
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        info = {"source_points": len(keypoints), "map_points": len(local_map.point_cloud())}
        return Estimate(np.array(T, dtype=np.float64), info)
