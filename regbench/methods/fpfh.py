"""FPFH features matched by RANSAC (Open3D), optionally refined by point-to-plane ICP: the classical global baseline.

Open3D's RANSAC draws from its own global generator, seeded here from ``seed`` before every call; its parallel
loop is a TBB deterministic reduction, so a run is repeatable for a given seed and thread count (its chunks, and
so the hypotheses drawn, depend on the thread count).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import Estimate
from ..errors import ConfigError
from ._common import (
    check_fraction,
    check_non_negative,
    check_positive,
    estimate_normals,
    limit_open3d_threads,
    open3d_cloud,
    search_param,
)
from .base import Method
from .open3d_icp import refine


@dataclass(frozen=True)
class FpfhRansacConfig:
    """Options of FPFH + RANSAC (distances in metres).

    Attributes:
        voxel_size: voxel edge of the downsampling applied to both clouds; features and RANSAC run on it.
        normal_radius: neighbourhood radius for normals (about 2 voxels).
        normal_max_nn: at most this many neighbours per normal.
        feature_radius: neighbourhood radius of the FPFH descriptor (about 5 voxels).
        feature_max_nn: at most this many neighbours per descriptor.
        mutual_filter: keep only feature matches that are each other's nearest neighbour.
        distance_threshold: RANSAC inlier distance, also the distance checker's bound (about 1.5 voxels).
        edge_length_ratio: the edge-length checker keeps a sample only if each edge between its points has about
            the same length in source and target: shorter / longer >= this (1 asks for equality, smaller is laxer).
        ransac_n: correspondences per RANSAC hypothesis.
        max_iterations: RANSAC iteration cap.
        confidence: RANSAC stops early once it is this sure of its best hypothesis.
        seed: seed of Open3D's random generator, set before every RANSAC call.
        refine: polish the RANSAC result with point-to-plane ICP (``icp-p2l`` with its defaults).
        refine_max_correspondence_distance: the refinement's correspondence bound.
    """

    voxel_size: float = 0.5
    normal_radius: float = 1.0
    normal_max_nn: int = 30
    feature_radius: float = 2.5
    feature_max_nn: int = 100
    mutual_filter: bool = True
    distance_threshold: float = 0.75
    edge_length_ratio: float = 0.9
    ransac_n: int = 3
    max_iterations: int = 100_000
    confidence: float = 0.999
    seed: int = 0
    refine: bool = True
    refine_max_correspondence_distance: float = 1.0

    def __post_init__(self) -> None:
        check_positive(
            self, "voxel_size", "normal_radius", "normal_max_nn", "feature_radius", "feature_max_nn",
            "distance_threshold", "max_iterations", "refine_max_correspondence_distance",
        )
        check_fraction(self, "edge_length_ratio", "confidence")
        check_non_negative(self, "seed")
        if self.ransac_n < 3:
            raise ConfigError(f"FpfhRansacConfig.ransac_n must be >= 3 (a rigid fit needs 3), got {self.ransac_n}")


class FpfhRansac(Method):
    name = "fpfh-ransac"
    libraries = ("open3d",)
    description = "Open3D FPFH features + RANSAC (global), refined by point-to-plane ICP."
    Config = FpfhRansacConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        import open3d as o3d

        reg = o3d.pipelines.registration
        cfg = self.config
        limit_open3d_threads(self.threads)
        clouds, features = [], []
        for points in (source, target):
            cloud = open3d_cloud(points, cfg.voxel_size)
            estimate_normals(cloud, cfg.normal_radius, cfg.normal_max_nn)
            clouds.append(cloud)
            features.append(reg.compute_fpfh_feature(cloud, search_param(cfg.feature_radius, cfg.feature_max_nn)))
        src, tgt = clouds

        o3d.utility.random.seed(cfg.seed)
        result = reg.registration_ransac_based_on_feature_matching(
            src, tgt, features[0], features[1], cfg.mutual_filter, cfg.distance_threshold,
            reg.TransformationEstimationPointToPoint(False), cfg.ransac_n,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.edge_length_ratio),
                reg.CorrespondenceCheckerBasedOnDistance(cfg.distance_threshold),
            ],
            reg.RANSACConvergenceCriteria(cfg.max_iterations, cfg.confidence),
        )
        T = np.array(result.transformation, dtype=np.float64)
        info = {
            "ransac_fitness": float(result.fitness),
            "ransac_inlier_rmse": float(result.inlier_rmse),
            "ransac_inliers": len(result.correspondence_set),
            "source_points": len(src.points),
            "target_points": len(tgt.points),
        }
        if cfg.refine:
            T, refined = refine(source, target, T, cfg.refine_max_correspondence_distance, self.threads)
            info.update(refined)
        return Estimate(T, info)
