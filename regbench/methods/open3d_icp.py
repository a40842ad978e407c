"""Open3D's local ICP family: point-to-point, point-to-plane and generalized ICP.

The three share one pipeline (range crop, voxel downsampling, surface estimation where the objective needs it,
``o3d.pipelines.registration``); only the estimation kind differs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from ..core import Estimate
from ..se3 import apply
from ._common import check_non_negative, check_positive, estimate_normals, limit_open3d_threads, open3d_cloud
from .base import Method

if TYPE_CHECKING:
    import open3d as o3d

IcpKind = Literal["point_to_point", "point_to_plane", "generalized"]


@dataclass(frozen=True)
class IcpConfig:
    """Options of Open3D point-to-point ICP.

    Attributes:
        voxel_size: voxel edge (m) of the downsampling applied to both clouds first.
        max_correspondence_distance: pairs farther apart than this (m) are not matched.
        max_iterations: iteration cap.
        relative_fitness: stop when the fitness changes by less than this between iterations.
        relative_rmse: stop when the inlier RMSE changes by less than this between iterations.
        max_range: drop points farther than this (m) from the sensor before anything else; 0 keeps all.
    """

    voxel_size: float = 0.3
    max_correspondence_distance: float = 1.0
    max_iterations: int = 50
    relative_fitness: float = 1e-6
    relative_rmse: float = 1e-6
    max_range: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self, "voxel_size", "max_correspondence_distance", "max_iterations")
        check_non_negative(self, "relative_fitness", "relative_rmse", "max_range")


@dataclass(frozen=True)
class SurfaceIcpConfig(IcpConfig):
    """Options of the ICP variants that need surface normals (GICP builds its covariances from them).

    Attributes:
        normal_radius: neighbourhood radius (m) for normal estimation.
        normal_max_nn: at most this many neighbours per normal.
    """

    normal_radius: float = 1.0
    normal_max_nn: int = 30

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "normal_radius", "normal_max_nn")


def _align(
    source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, kind: IcpKind, cfg: IcpConfig
) -> tuple[np.ndarray, dict[str, Any]]:
    """Run one Open3D ICP of ``kind`` from the identity on clouds that carry what the kind needs.

    Returns:
        The float64 4x4 transform mapping source into target, and Open3D's fitness, inlier RMSE and number of
        inlier correspondences (Open3D does not report its iteration count).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    criteria = reg.ICPConvergenceCriteria(
        relative_fitness=cfg.relative_fitness, relative_rmse=cfg.relative_rmse, max_iteration=cfg.max_iterations
    )
    args = (source, target, cfg.max_correspondence_distance, np.eye(4))
    if kind == "generalized":
        result = reg.registration_generalized_icp(*args, reg.TransformationEstimationForGeneralizedICP(), criteria)
    elif kind == "point_to_plane":
        result = reg.registration_icp(*args, reg.TransformationEstimationPointToPlane(), criteria)
    else:
        result = reg.registration_icp(*args, reg.TransformationEstimationPointToPoint(), criteria)
    info = {
        "fitness": float(result.fitness),
        "inlier_rmse": float(result.inlier_rmse),
        "correspondences": len(result.correspondence_set),
    }
    return np.array(result.transformation, dtype=np.float64), info


class _Open3dIcp(Method):
    """The shared pipeline; subclasses choose ``kind`` (and a Config with surface options where it needs them)."""

    kind: ClassVar[IcpKind]
    Config: ClassVar[type] = IcpConfig
    libraries = ("open3d",)

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        cfg = self.config
        limit_open3d_threads(self.threads)
        src = open3d_cloud(source, cfg.voxel_size, cfg.max_range)
        tgt = open3d_cloud(target, cfg.voxel_size, cfg.max_range)
        # Point-to-plane needs target normals; GICP needs both, from which Open3D builds the paper's plane-like
        # covariances. (Covariances from estimate_covariances would be used raw: near singular on planes, they
        # derail GICP on real scans.)
        needs_normals = {"point_to_point": (), "point_to_plane": (tgt,), "generalized": (src, tgt)}[self.kind]
        for cloud in needs_normals:
            estimate_normals(cloud, cfg.normal_radius, cfg.normal_max_nn)
        T, info = _align(src, tgt, self.kind, cfg)
        info.update(source_points=len(src.points), target_points=len(tgt.points))
        return Estimate(T, info)


class PointToPointICP(_Open3dIcp):
    name = "icp"
    description = "Open3D point-to-point ICP on voxel-downsampled clouds (local; needs a good start)."
    kind = "point_to_point"
    Config = IcpConfig


class PointToPlaneICP(_Open3dIcp):
    name = "icp-p2l"
    description = "Open3D point-to-plane ICP on voxel-downsampled clouds with estimated target normals (local)."
    kind = "point_to_plane"
    Config = SurfaceIcpConfig


class GeneralizedICP(_Open3dIcp):
    name = "gicp"
    description = "Open3D generalized (plane-to-plane) ICP on voxel-downsampled clouds (local)."
    kind = "generalized"
    Config = SurfaceIcpConfig


def refine(
    source: np.ndarray, target: np.ndarray, T_coarse: np.ndarray, max_correspondence_distance: float, threads: int
) -> tuple[np.ndarray, dict[str, Any]]:
    """Polish a global method's estimate with ``icp-p2l`` (its pipeline and defaults otherwise), started at it.

    The source is moved by ``T_coarse`` and registered from the identity, as the harness does with an initial
    guess, so the refinement is exactly the registered point-to-plane method.

    Returns:
        The composed transform (source into target) and the refinement's facts, keys prefixed ``refine_``.
    """
    config = SurfaceIcpConfig(max_correspondence_distance=max_correspondence_distance)
    fine = PointToPlaneICP(config, threads=threads).register(apply(T_coarse, source), target)
    return fine.T @ T_coarse, {f"refine_{key}": value for key, value in fine.info.items()}
