"""The FPFH front end shared by every correspondence-based estimator, and FPFH + RANSAC on top of it.

One front end, so that a table of ``fpfh-ransac``, ``fpfh-sc2pcr`` and ``fpfh-mac`` compares estimators and not
features: each method's config inherits :class:`FpfhFeaturesConfig`, and :func:`fpfh_correspondences` turns a
pair into the same correspondences for all of them (same keypoints, same descriptors, same matches, same seed).
Its defaults are the FPFH set-up of the published KITTI rows (PointDSC's pre-processing, reused by SC2-PCR and
MAC): 0.3 m voxels, normals within 0.6 m, descriptors within 1.5 m, 8000 keypoints drawn from each cloud, each
source keypoint matched to its nearest target descriptor. ``-o voxel_size=...`` etc. change it for all three.

Open3D's RANSAC draws from its own global generator, seeded here from ``seed`` before every call, so a run at one
thread (``--threads 1``, the default) is repeatable for a given seed. With more threads, the threads of its
parallel loop take their hypotheses from that one generator in whatever order they reach it: results can then
differ between runs (seen once in a test process under heavy load).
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
class FpfhFeaturesConfig:
    """The shared FPFH front end (distances in metres).

    Attributes:
        voxel_size: voxel edge of the downsampling applied to both clouds; keypoints are the voxel centroids.
        normal_radius: neighbourhood radius for normals (2 voxels).
        normal_max_nn: at most this many neighbours per normal.
        feature_radius: neighbourhood radius of the FPFH descriptor (5 voxels).
        feature_max_nn: at most this many neighbours per descriptor.
        max_keypoints: draw at most this many keypoints from each cloud (SC2-PCR's ``num_node``), 0 for all.
        mutual_filter: keep only matches that are each other's nearest neighbour (off in the KITTI set-up).
        seed: seeds the keypoint draw (and RANSAC's generator in ``fpfh-ransac``).
    """

    voxel_size: float = 0.3
    normal_radius: float = 0.6
    normal_max_nn: int = 30
    feature_radius: float = 1.5
    feature_max_nn: int = 100
    max_keypoints: int = 8000
    mutual_filter: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        check_positive(self, "voxel_size", "normal_radius", "normal_max_nn", "feature_radius", "feature_max_nn")
        check_non_negative(self, "max_keypoints", "seed")


@dataclass(frozen=True)
class Correspondences:
    """Putative matches: ``source[i]`` is matched to ``target[i]`` (both (K, 3) float64)."""

    source: np.ndarray
    target: np.ndarray
    info: dict


def _keypoints_and_features(points: np.ndarray, cfg: FpfhFeaturesConfig, rng: np.random.Generator):
    import open3d as o3d

    cloud = open3d_cloud(points, cfg.voxel_size)
    estimate_normals(cloud, cfg.normal_radius, cfg.normal_max_nn)
    features = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, search_param(cfg.feature_radius, cfg.feature_max_nn)
    )
    xyz = np.asarray(cloud.points)
    descriptors = np.asarray(features.data).T
    if cfg.max_keypoints and len(xyz) > cfg.max_keypoints:
        keep = rng.choice(len(xyz), cfg.max_keypoints, replace=False)  # in draw order: a prefix is a random subset
        xyz, descriptors = xyz[keep], descriptors[keep]
    # Unit descriptors, as the published pipelines match them (nearest by cosine = nearest by L2 on the sphere).
    descriptors = descriptors / (np.linalg.norm(descriptors, axis=1, keepdims=True) + 1e-6)
    return xyz, descriptors, len(cloud.points)


def _nearest(queries: np.ndarray, database: np.ndarray) -> np.ndarray:
    """Index of the nearest unit descriptor in ``database`` for each query: the largest dot product, exact."""
    nearest = np.empty(len(queries), dtype=np.int64)
    for start in range(0, len(queries), 1024):
        nearest[start:start + 1024] = np.argmax(queries[start:start + 1024] @ database.T, axis=1)
    return nearest


def fpfh_correspondences(
    source: np.ndarray, target: np.ndarray, cfg: FpfhFeaturesConfig, threads: int = 1
) -> Correspondences:
    """Keypoints, FPFH descriptors and nearest-descriptor matches for one pair (source -> target)."""
    limit_open3d_threads(threads)
    rng = np.random.default_rng(cfg.seed)
    src_xyz, src_desc, src_points = _keypoints_and_features(source, cfg, rng)
    tgt_xyz, tgt_desc, tgt_points = _keypoints_and_features(target, cfg, rng)
    if len(src_xyz) < 3 or len(tgt_xyz) < 3:
        raise ValueError(f"too few keypoints after {cfg.voxel_size} m voxels: {len(src_xyz)} / {len(tgt_xyz)}")
    nearest = _nearest(src_desc, tgt_desc)
    rows = np.arange(len(src_xyz))
    if cfg.mutual_filter:
        rows = rows[_nearest(tgt_desc, src_desc)[nearest] == rows]
    info = {
        "source_points": src_points,
        "target_points": tgt_points,
        "correspondences": len(rows),
    }
    return Correspondences(src_xyz[rows], tgt_xyz[nearest[rows]], info)


@dataclass(frozen=True)
class FpfhRansacConfig(FpfhFeaturesConfig):
    """Options of FPFH + RANSAC: the front end's (above), then RANSAC's (distances in metres).

    Attributes:
        distance_threshold: RANSAC inlier distance, also the distance checker's bound (2 voxels, the KITTI
            inlier threshold of SC2-PCR and MAC).
        edge_length_ratio: the edge-length checker keeps a sample only if each edge between its points has about
            the same length in source and target: shorter / longer >= this (1 asks for equality, smaller is laxer).
        ransac_n: correspondences per RANSAC hypothesis.
        max_iterations: RANSAC iteration cap.
        confidence: RANSAC stops early once it is this sure of its best hypothesis.
        refine: polish the RANSAC result with point-to-plane ICP (``icp-p2l`` with its defaults).
        refine_max_correspondence_distance: the refinement's correspondence bound.
    """

    distance_threshold: float = 0.6
    edge_length_ratio: float = 0.9
    ransac_n: int = 3
    max_iterations: int = 100_000
    confidence: float = 0.999
    refine: bool = True
    refine_max_correspondence_distance: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "distance_threshold", "max_iterations", "refine_max_correspondence_distance")
        check_fraction(self, "edge_length_ratio", "confidence")
        if self.ransac_n < 3:
            raise ConfigError(f"FpfhRansacConfig.ransac_n must be >= 3 (a rigid fit needs 3), got {self.ransac_n}")


class FpfhRansac(Method):
    name = "fpfh-ransac"
    libraries = ("open3d",)
    description = "FPFH correspondences (shared front end) + Open3D RANSAC (global), refined by point-to-plane ICP."
    Config = FpfhRansacConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        import open3d as o3d

        reg = o3d.pipelines.registration
        cfg = self.config
        matches = fpfh_correspondences(source, target, cfg, self.threads)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(matches.source))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(matches.target))
        pairs = np.repeat(np.arange(len(matches.source), dtype=np.int32)[:, None], 2, axis=1)

        o3d.utility.random.seed(cfg.seed)
        result = reg.registration_ransac_based_on_correspondence(
            src, tgt, o3d.utility.Vector2iVector(pairs), cfg.distance_threshold,
            reg.TransformationEstimationPointToPoint(False), cfg.ransac_n,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(cfg.edge_length_ratio),
                reg.CorrespondenceCheckerBasedOnDistance(cfg.distance_threshold),
            ],
            reg.RANSACConvergenceCriteria(cfg.max_iterations, cfg.confidence),
        )
        T = np.array(result.transformation, dtype=np.float64)
        info = dict(matches.info)
        info.update(ransac_fitness=float(result.fitness), ransac_inliers=len(result.correspondence_set))
        if cfg.refine:
            T, refined = refine(source, target, T, cfg.refine_max_correspondence_distance, self.threads)
            info.update(refined)
        return Estimate(T, info)
