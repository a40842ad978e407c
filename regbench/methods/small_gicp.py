"""small_gicp's GICP and VGICP (Koide's fast, multi-threaded implementations).

small_gicp names everything target-first (``align(target, source)``, ``T_target_source``); this module keeps that
order at the call sites and returns ``T_target_source``, which is the harness's source-into-target transform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..core import Estimate
from ._common import check_non_negative, check_positive
from .base import Method

if TYPE_CHECKING:
    import small_gicp


@dataclass(frozen=True)
class SmallGicpConfig:
    """Options of small_gicp GICP.

    Attributes:
        downsampling_resolution: voxel edge (m) of the downsampling applied to both clouds.
        max_correspondence_distance: pairs farther apart than this (m) are not matched.
        num_neighbors: neighbours per covariance estimate.
        max_iterations: iteration cap (Gauss-Newton / Levenberg-Marquardt steps).
        rotation_epsilon: convergence when a step rotates by less than this (radians).
        translation_epsilon: convergence when a step translates by less than this (m).
    """

    downsampling_resolution: float = 0.25
    max_correspondence_distance: float = 1.0
    num_neighbors: int = 20
    max_iterations: int = 30
    rotation_epsilon: float = 0.1 * np.pi / 180.0
    translation_epsilon: float = 1e-3

    def __post_init__(self) -> None:
        check_positive(
            self, "downsampling_resolution", "max_correspondence_distance", "num_neighbors", "max_iterations"
        )
        check_non_negative(self, "rotation_epsilon", "translation_epsilon")


@dataclass(frozen=True)
class SmallVgicpConfig(SmallGicpConfig):
    """Options of small_gicp VGICP.

    Attributes:
        voxel_resolution: edge (m) of the Gaussian voxels the target is summarised into; VGICP matches each source
            point to the voxel it falls in (and its neighbours), so this also bounds the reach of a match.
    """

    voxel_resolution: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "voxel_resolution")


class _SmallGicpBase(Method):
    """Shared pipeline: downsample and estimate covariances for both clouds, then align source to target."""

    Config: ClassVar[type] = SmallGicpConfig
    libraries = ("small_gicp",)

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        import small_gicp

        cfg = self.config
        target_cloud, target_tree = small_gicp.preprocess_points(
            np.asarray(target, dtype=np.float64), cfg.downsampling_resolution, cfg.num_neighbors, self.threads
        )
        source_cloud, _ = small_gicp.preprocess_points(
            np.asarray(source, dtype=np.float64), cfg.downsampling_resolution, cfg.num_neighbors, self.threads
        )
        result = self._align(target_cloud, target_tree, source_cloud)
        info = {
            "converged": bool(result.converged),
            "iterations": int(result.iterations),
            "correspondences": int(result.num_inliers),
            "error": float(result.error),
            "source_points": int(source_cloud.size()),
            "target_points": int(target_cloud.size()),
        }
        return Estimate(np.array(result.T_target_source, dtype=np.float64), info)

    def _align(
        self, target: small_gicp.PointCloud, target_tree: small_gicp.KdTree, source: small_gicp.PointCloud
    ) -> small_gicp.RegistrationResult:
        """Align the prepared source to the prepared target (target first, in small_gicp's order)."""
        raise NotImplementedError

    def _criteria(self) -> dict[str, Any]:
        """The keyword arguments both ``small_gicp.align`` overloads take alike."""
        cfg = self.config
        return {
            "max_correspondence_distance": cfg.max_correspondence_distance,
            "num_threads": self.threads,
            "max_iterations": cfg.max_iterations,
            "rotation_epsilon": cfg.rotation_epsilon,
            "translation_epsilon": cfg.translation_epsilon,
        }


class SmallGICP(_SmallGicpBase):
    name = "small-gicp"
    description = "small_gicp generalized ICP on voxel-downsampled clouds (local, multi-threaded)."
    Config = SmallGicpConfig

    def _align(
        self, target: small_gicp.PointCloud, target_tree: small_gicp.KdTree, source: small_gicp.PointCloud
    ) -> small_gicp.RegistrationResult:
        import small_gicp

        return small_gicp.align(target, source, target_tree, registration_type="GICP", **self._criteria())


class SmallVGICP(_SmallGicpBase):
    name = "vgicp"
    description = "small_gicp voxelized GICP: source points against Gaussian voxels of the target (local)."
    Config = SmallVgicpConfig

    def _align(
        self, target: small_gicp.PointCloud, target_tree: small_gicp.KdTree, source: small_gicp.PointCloud
    ) -> small_gicp.RegistrationResult:
        import small_gicp

        voxel_map = small_gicp.GaussianVoxelMap(self.config.voxel_resolution)
        voxel_map.insert(target)
        return small_gicp.align(voxel_map, source, **self._criteria())
