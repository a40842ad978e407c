"""SC2-PCR (Chen et al., CVPR 2022): second-order spatial compatibility over FPFH correspondences.

Two matches are compatible when they preserve the distance between them (|d_src - d_tgt| small). SC2-PCR counts,
for a pair of matches, how many other matches are compatible with both (the second-order measure), which
separates inliers far better than first-order compatibility. The steps, as in the authors' ``SC2_PCR.py``:

1. first-order measure ``SC = max(0, 1 - d^2 / d_thre^2)``; its leading eigenvector scores each match;
2. seeds: matches whose score is the highest within ``nms_radius`` (in the source), the best ``ratio * N``;
3. for each seed, SC2 = (tight compatibility) squared, masked by compatibility with the seed; the ``k1`` matches
   with the highest SC2, then the ``k2`` of those most consistent with the first of them, weighted by the leading
   eigenvector of their local SC matrix, give one rigid hypothesis by weighted SVD;
4. the hypothesis with the most matches within ``inlier_threshold`` wins, and is refined by re-fitting to its
   inliers (within ``refine_threshold``) until their number stops changing.

Defaults are the published KITTI configuration (``config_json/config_KITTI.json``). Where this differs from the
authors' code (sparse SC2 product, float64 fits, tie order): ``docs/baselines.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import Estimate
from ..errors import ConfigError
from ._common import check_fraction, check_non_negative, check_positive
from .base import Method
from .consensus import pairwise_distances, power_iteration, residuals, row_chunks, score_hypotheses, weighted_rigid_fit
from .fpfh import FpfhFeaturesConfig, fpfh_correspondences


@dataclass(frozen=True)
class Sc2PcrConfig(FpfhFeaturesConfig):
    """SC2-PCR's options (after the shared FPFH front end's); defaults are its KITTI configuration.

    Attributes:
        d_thre: compatibility distance (m): matches i, j are compatible when |d_src - d_tgt| < d_thre (the
            second-order count uses d_thre / 2, the local refit 2 d_thre for its hard measure).
        inlier_threshold: residual (m) under which a match counts for a hypothesis.
        nms_radius: seeds are local maxima of the eigenvector score within this radius (m) in the source.
        ratio: at most ``ratio * N`` seeds.
        k1: first-stage consensus set size per seed.
        k2: second-stage consensus set size per seed.
        num_iterations: power-iteration cap.
        max_points: use at most the first this many correspondences.
        refine_threshold: inlier residual (m) of the final refinement (1.2 m in the KITTI code path).
        refine_iterations: refinement rounds (0 skips the refinement).
    """

    d_thre: float = 0.1
    inlier_threshold: float = 0.6
    nms_radius: float = 0.6
    ratio: float = 0.2
    k1: int = 30
    k2: int = 20
    num_iterations: int = 20
    max_points: int = 8000
    refine_threshold: float = 1.2
    refine_iterations: int = 20

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "d_thre", "inlier_threshold", "nms_radius", "k1", "k2", "num_iterations",
                       "max_points", "refine_threshold")
        check_fraction(self, "ratio")
        check_non_negative(self, "refine_iterations")
        if self.k2 > self.k1:
            raise ConfigError(f"Sc2PcrConfig.k2 ({self.k2}) must not exceed k1 ({self.k1})")


def _descending(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Indices sorting ``values`` from high to low, ties by position (torch's GPU sort leaves them unspecified)."""
    return np.argsort(-values, axis=axis, kind="stable")


def _seeds(near, confidence: np.ndarray, count: int) -> np.ndarray:
    """Non-maximum suppression over the sparse neighbourhood ``near`` (source distance < nms_radius): matches
    scoring highest among their neighbours first, then the others at score 0 (as the authors' code does)."""
    rows, cols = near.nonzero()
    beaten = np.zeros(len(confidence), dtype=bool)
    beaten[rows[confidence[cols] > confidence[rows]]] = True
    return _descending(confidence * ~beaten)[:count]


def _seed_hypotheses(seeds, sc2, source, target, cfg: Sc2PcrConfig) -> np.ndarray:
    """One weighted-SVD hypothesis per seed from its two-stage consensus set: (S, 4, 4)."""
    n = len(source)
    k1, k2 = (cfg.k1, cfg.k2) if cfg.k1 <= n else (4, 4)
    knn = _descending(sc2, axis=1)[:, :k1]  # (S, k1)
    src, tgt = source[knn], target[knn]  # (S, k1, 3)

    def local_inconsistency(a, b):
        da = np.linalg.norm(a[:, :, None] - a[:, None], axis=-1)
        db = np.linalg.norm(b[:, :, None] - b[:, None], axis=-1)
        return np.abs(da - db)

    hard = (local_inconsistency(src, tgt) < cfg.d_thre).astype(np.float32)
    first_row = (hard[:, :1, :] @ hard)[:, 0, :]  # local SC2 of the consensus set's first member
    fine = _descending(first_row, axis=1)[:, :k2]
    src = np.take_along_axis(src, fine[..., None], axis=1)
    tgt = np.take_along_axis(tgt, fine[..., None], axis=1)
    local = np.clip(1.0 - local_inconsistency(src, tgt) ** 2 / cfg.d_thre**2, 0.0, None).astype(np.float32)
    local[:, np.arange(k2), np.arange(k2)] = 0.0
    weights = power_iteration(local, cfg.num_iterations)
    weights = weights / (weights.sum(axis=1, keepdims=True) + 1e-6)
    return weighted_rigid_fit(src, tgt, weights)


def _refine(T: np.ndarray, source, target, threshold: float, iterations: int) -> tuple[np.ndarray, int]:
    previous = 0
    for _ in range(iterations):
        d = residuals(T[None], source, target)[0]
        inliers = d < threshold
        count = int(inliers.sum())
        if count == previous or count < 3:
            break
        previous = count
        T = weighted_rigid_fit(source[inliers], target[inliers], 1.0 / (1.0 + (d[inliers] / threshold) ** 2))
    return T, previous


def sc2pcr(source: np.ndarray, target: np.ndarray, cfg: Sc2PcrConfig) -> tuple[np.ndarray, dict]:
    """SC2-PCR on correspondences ``source[i] <-> target[i]`` ((N, 3) each): the transform and its facts."""
    from scipy import sparse

    source = np.asarray(source, dtype=np.float32)[: cfg.max_points]
    target = np.asarray(target, dtype=np.float32)[: cfg.max_points]
    n = len(source)
    if n < 3:
        raise ValueError(f"SC2-PCR needs at least 3 correspondences, got {n}")

    sc = np.empty((n, n), dtype=np.float32)
    hard = np.empty((n, n), dtype=bool)
    tight_parts, near_parts = [], []
    for rows in row_chunks(n):
        d_src = pairwise_distances(source, rows)
        near_parts.append(sparse.csr_matrix(d_src < cfg.nms_radius))
        d = np.abs(d_src - pairwise_distances(target, rows))
        hard[rows] = d < cfg.d_thre
        tight_parts.append(sparse.csr_matrix(d < cfg.d_thre / 2, dtype=np.float32))
        sc[rows] = np.clip(1.0 - d**2 / cfg.d_thre**2, 0.0, None)
    tight = sparse.vstack(tight_parts).tocsr()

    confidence = power_iteration(sc[None], cfg.num_iterations)[0]
    del sc
    seeds = _seeds(sparse.vstack(near_parts).tocsr(), confidence, int(n * cfg.ratio))
    # Second order: how many matches are tightly compatible with both; a sparse product, exact counts.
    sc2 = np.asarray((tight[seeds] @ tight).todense(), dtype=np.float32) * hard[seeds]
    hypotheses = _seed_hypotheses(seeds, sc2, source, target, cfg)
    fitness = score_hypotheses(hypotheses, source, target, cfg.inlier_threshold, "count")
    best = int(np.argmax(fitness))
    T, refined = _refine(hypotheses[best], source, target, cfg.refine_threshold, cfg.refine_iterations)
    inliers = int((residuals(T[None], source, target)[0] < cfg.inlier_threshold).sum())
    info = {"seeds": len(seeds), "best_seed_inliers": int(fitness[best]), "refine_inliers": refined, "inliers": inliers}
    return T, info


class FpfhSC2PCR(Method):
    name = "fpfh-sc2pcr"
    libraries = ("open3d", "scipy.sparse")
    description = "SC2-PCR (CVPR 2022): second-order spatial compatibility over the shared FPFH matches (global)."
    Config = Sc2PcrConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        matches = fpfh_correspondences(source, target, self.config, self.threads)
        T, info = sc2pcr(matches.source, matches.target, self.config)
        return Estimate(T, {**matches.info, **info})
