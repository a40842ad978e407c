"""KISS-Matcher: global registration from Faster-PFH features, graph-based pruning and a GNC solver.

The binding's ``estimate(src, tgt)`` takes the source first and returns the rotation and translation that map the
source into the target. The matcher keeps state between calls, so a fresh one is built for every pair. Its
internal parallelism has no thread knob in the binding, so ``threads`` only binds the optional refinement.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..core import Estimate
from ..se3 import make_T
from ._common import check_positive
from .base import Method
from .open3d_icp import refine


@dataclass(frozen=True)
class KissMatcherConfig:
    """Options of KISS-Matcher (the binding's ``KISSMatcherConfig``, same names and defaults).

    Attributes:
        voxel_size: voxel edge (m) of the downsampling; the feature radii and noise bounds scale with it.
        use_voxel_sampling: downsample the input by ``voxel_size`` first (off only for pre-sampled clouds).
        use_quatro: estimate yaw only, with roll and pitch fixed (for ground vehicles on level ground).
        thr_linearity: keypoints whose neighbourhood is more linear than this are dropped (1 keeps all).
        num_max_corr: cap on the initial feature correspondences.
        normal_r_gain: normal radius as a multiple of ``voxel_size``.
        fpfh_r_gain: Faster-PFH radius as a multiple of ``voxel_size``.
        robin_noise_bound_gain: pruning (ROBIN) noise bound as a multiple of ``voxel_size``.
        solver_noise_bound_gain: GNC solver noise bound as a multiple of ``voxel_size``.
        enable_noise_bound_clamping: let the matcher clamp the noise bounds to sane values.
        refine: polish the estimate with point-to-plane ICP (``icp-p2l`` with its defaults). Off by default so
            that ``kiss-matcher`` measures the matcher itself.
        refine_max_correspondence_distance: the refinement's correspondence bound (m).
    """

    voxel_size: float = 0.3
    use_voxel_sampling: bool = True
    use_quatro: bool = False
    thr_linearity: float = 1.0
    num_max_corr: int = 5000
    normal_r_gain: float = 3.0
    fpfh_r_gain: float = 5.0
    robin_noise_bound_gain: float = 1.0
    solver_noise_bound_gain: float = 0.75
    enable_noise_bound_clamping: bool = True
    refine: bool = False
    refine_max_correspondence_distance: float = 1.0

    def __post_init__(self) -> None:
        check_positive(
            self, "voxel_size", "thr_linearity", "num_max_corr", "normal_r_gain", "fpfh_r_gain",
            "robin_noise_bound_gain", "solver_noise_bound_gain", "refine_max_correspondence_distance",
        )


class KissMatcher(Method):
    name = "kiss-matcher"
    libraries = ("kiss_matcher",)
    description = "KISS-Matcher global registration (Faster-PFH, ROBIN pruning, GNC solver); optional ICP refine."
    Config = KissMatcherConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        import kiss_matcher

        cfg = self.config
        options = {f.name: getattr(cfg, f.name) for f in fields(cfg) if not f.name.startswith("refine")}
        matcher = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(**options))
        solution = matcher.estimate(
            np.ascontiguousarray(source, dtype=np.float32), np.ascontiguousarray(target, dtype=np.float32)
        )
        T = make_T(np.asarray(solution.rotation), np.asarray(solution.translation))
        info = {
            "valid": bool(solution.valid),
            "rotation_inliers": int(matcher.get_num_rotation_inliers()),
            "inliers": int(matcher.get_num_final_inliers()),
        }
        if cfg.refine:
            T, refined = refine(source, target, T, cfg.refine_max_correspondence_distance, self.threads)
            info.update(refined)
        return Estimate(T, info)
