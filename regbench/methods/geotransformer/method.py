"""The registry's ``geotransformer``: GeoTransformer (Qin et al., CVPR 2022) behind ``register(P, Q)``.

Importing this module loads no torch. The network (model.py) reuses PosDiffNet's voxel pyramid and KPConv-FPN
(nn/pyramid.py, kpconv.py), its dual-normalised superpoint scores, Sinkhorn, mutual top-k, LGR and
circle / NLL losses; GeoTransformer's own parts are the geometric structure embedding, the geometric transformer
and the point-to-node partition of the fine points into patches (each point in the patch of its nearest node).

Presets: ``paper`` is the published KITTI configuration (voxel 0.3 m, 5 stages, init_dim 64, 256-d fine features,
transformer width 128 with 4 heads and 3 self/cross pairs, sigma_d 4.8 m, sigma_a 15 deg, k 3, 128 points per
patch, 256 superpoint correspondences, 100 Sinkhorn iterations, LGR radius 0.6 m) in the authors' released layers,
so that their ``geotransformer-kitti.pth.tar`` loads (``-o checkpoint=...``, mapped by release.py);
``paper-3dmatch`` is their 3DMatch configuration (voxel 2.5 cm, 4 stages, transformer width 256, sigma_d 0.2 m,
64 points per patch, top-3 point matches, LGR radius 0.1 m), for ``geotransformer-3dmatch.pth.tar``; ``mini`` (the
default, shipped weights) is small enough to train on two CPU cores.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from ... import se3
from ...core import Estimate
from ...errors import ConfigError
from .._common import check_fraction, check_non_negative, check_positive
from .._learned import LearnedMethod, PresetConfig

_COMMON: dict[str, Any] = {
    "kpconv_radius": 4.25, "kpconv_sigma": 2.0, "kernel_points": 15, "fine_stage": 2, "heads": 4,
    "blocks": 3, "sigma_a": 15.0, "angle_k": 3, "angle_reduction": "max", "point_topk": 2,
    "point_threshold": 0.05, "lgr_min_correspondences": 3, "lgr_refine_steps": 5, "circle_pos_margin": 0.1,
    "circle_neg_margin": 1.4, "circle_log_scale": 40.0, "circle_pos_overlap": 0.1, "layers": "regbench",
}
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**_COMMON, "voxel_size": 0.3, "num_stages": 5, "max_points": 30000, "max_neighbors": 36,
              "init_dim": 64, "fine_dim": 256, "hidden_dim": 128, "output_dim": 256, "sigma_d": 4.8,
              "patch_points": 128, "superpoint_matches": 256, "train_patch_pairs": 128, "sinkhorn_iters": 100,
              "lgr_acceptance_radius": 0.6, "matching_radius": 0.6, "layers": "released"},
    "paper-3dmatch": {**_COMMON, "voxel_size": 0.025, "num_stages": 4, "max_points": 30000, "max_neighbors": 38,
                      "kpconv_radius": 2.5, "init_dim": 64, "fine_dim": 256, "hidden_dim": 256, "output_dim": 256,
                      "sigma_d": 0.2, "patch_points": 64, "superpoint_matches": 256, "train_patch_pairs": 128,
                      "sinkhorn_iters": 100, "point_topk": 3, "lgr_acceptance_radius": 0.1, "matching_radius": 0.05,
                      "layers": "released"},
    "mini": {**_COMMON, "voxel_size": 0.6, "num_stages": 4, "max_points": 4096, "max_neighbors": 20,
             "init_dim": 16, "fine_dim": 32, "hidden_dim": 32, "output_dim": 64, "sigma_d": 4.8,
             "patch_points": 32, "superpoint_matches": 128, "train_patch_pairs": 64, "sinkhorn_iters": 20,
             "lgr_acceptance_radius": 1.2, "matching_radius": 0.6},  # labels: half the 1.2 m consecutive motion
}


@dataclass(frozen=True)
class GeoTransformerConfig(PresetConfig):
    """Options of GeoTransformer (distances in metres). ``None``: from the preset.

    Attributes:
        preset: ``mini`` (default, shipped weights), ``paper`` (the published KITTI configuration) or
            ``paper-3dmatch`` (the published 3DMatch configuration); both load the authors' ``.pth.tar``.
        device: ``cpu`` or ``cuda`` (``cuda:N``).
        checkpoint: a checkpoint to load; empty: the shipped weights where they fit, else the random initialisation.
        seed: seed of the random initialisation (inference is deterministic).
        voxel_size: voxel edge of the first pyramid level; level s has ``voxel_size * 2**s``.
        num_stages: KPConv-FPN stages; the last level's points are the superpoints (nodes).
        max_points: point budget per cloud after the first voxelisation (a uniform stride over the voxels).
        max_neighbors: neighbours per KPConv neighbourhood.
        kpconv_radius: KPConv radius in voxels of its level.
        kpconv_sigma: KPConv kernel influence in voxels of its level.
        kernel_points: kernel points per KPConv.
        init_dim: width of the first KPConv; the superpoint features have ``init_dim * 2**num_stages``.
        fine_stage: pyramid level (1-based) of the dense points (GeoTransformer: 2).
        fine_dim: width of the dense point features (the decoder's output).
        hidden_dim: width of the geometric transformer (and of its structure embedding).
        output_dim: width of the superpoint features after the transformer.
        heads: attention heads.
        blocks: (self, cross) pairs of the geometric transformer.
        sigma_d: distance temperature of the structure embedding (metres).
        sigma_a: angle temperature of the structure embedding (degrees).
        angle_k: neighbours of each superpoint for the triplet angles.
        angle_reduction: ``max`` or ``mean`` over the k angle embeddings.
        patch_points: at most this many dense points per patch (the nearest of those assigned to the node).
        superpoint_matches: superpoint correspondences kept by the dual-normalised top-k at inference.
        train_patch_pairs: ground-truth superpoint correspondences (sampled) whose points enter the NLL loss.
        sinkhorn_iters: Sinkhorn iterations of the point matching.
        point_topk: a point pair must be within the top-k of its row and of its column (mutual).
        point_threshold: and have a matching probability above this.
        lgr_acceptance_radius: inlier radius of local-to-global registration.
        lgr_refine_steps: global refinement steps of local-to-global registration.
        lgr_min_correspondences: a patch pair needs this many correspondences for its local transform.
        matching_radius: ground truth: point overlap / correspondence distance (losses only).
        circle_pos_margin: circle-loss positive margin (and optimum).
        circle_neg_margin: circle-loss negative margin (and optimum).
        circle_log_scale: circle-loss scale (GeoTransformer's KITTI: 40).
        circle_pos_overlap: superpoint pairs overlapping more than this are positives.
        layers: ``regbench`` or ``released`` (the authors' layers: biases, GroupNorm 32, their KPConv neighbour
            count, the target first in cross-attention; see nn/kpconv.py).
    """

    preset: Literal["mini", "paper", "paper-3dmatch"] = "mini"
    device: str = "cpu"
    checkpoint: str = ""
    seed: int = 0
    voxel_size: float | None = None
    num_stages: int | None = None
    max_points: int | None = None
    max_neighbors: int | None = None
    kpconv_radius: float | None = None
    kpconv_sigma: float | None = None
    kernel_points: int | None = None
    init_dim: int | None = None
    fine_stage: int | None = None
    fine_dim: int | None = None
    hidden_dim: int | None = None
    output_dim: int | None = None
    heads: int | None = None
    blocks: int | None = None
    sigma_d: float | None = None
    sigma_a: float | None = None
    angle_k: int | None = None
    angle_reduction: Literal["max", "mean"] | None = None
    patch_points: int | None = None
    superpoint_matches: int | None = None
    train_patch_pairs: int | None = None
    sinkhorn_iters: int | None = None
    point_topk: int | None = None
    point_threshold: float | None = None
    lgr_acceptance_radius: float | None = None
    lgr_refine_steps: int | None = None
    lgr_min_correspondences: int | None = None
    matching_radius: float | None = None
    circle_pos_margin: float | None = None
    circle_neg_margin: float | None = None
    circle_log_scale: float | None = None
    circle_pos_overlap: float | None = None
    layers: Literal["regbench", "released"] | None = None

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = PRESETS
    ARCH_FIELDS: ClassVar[tuple[str, ...]] = (
        "voxel_size", "num_stages", "max_neighbors", "kpconv_radius", "kpconv_sigma", "kernel_points", "init_dim",
        "fine_stage", "fine_dim", "hidden_dim", "output_dim", "heads", "blocks", "sigma_d", "sigma_a", "angle_k",
        "angle_reduction", "patch_points", "layers",
    )
    ARCH_DEFAULTS: ClassVar[dict[str, Any]] = {"layers": "regbench"}
    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = (
        "max_points", "superpoint_matches", "sinkhorn_iters", "point_topk", "point_threshold",
        "lgr_acceptance_radius", "lgr_refine_steps", "lgr_min_correspondences",
    )

    def _validate(self) -> None:
        check_positive(self, "voxel_size", "num_stages", "max_points", "max_neighbors", "kpconv_radius",
                       "kpconv_sigma", "kernel_points", "init_dim", "fine_dim", "hidden_dim", "output_dim", "heads",
                       "blocks", "sigma_d", "sigma_a", "angle_k", "patch_points", "superpoint_matches",
                       "train_patch_pairs", "sinkhorn_iters", "point_topk", "lgr_acceptance_radius",
                       "lgr_min_correspondences", "matching_radius", "circle_log_scale")
        check_non_negative(self, "seed", "lgr_refine_steps", "circle_pos_margin")
        check_fraction(self, "circle_pos_overlap")
        if not 1 <= self.fine_stage < self.num_stages:
            raise ConfigError(f"fine_stage must be in [1, num_stages), got {self.fine_stage} with "
                              f"num_stages={self.num_stages}")
        if self.layers == "released" and self.init_dim % 64:
            raise ConfigError(f"layers=released needs init_dim a multiple of 64 (its narrowest GroupNorm, 32 groups, "
                              f"has init_dim / 2 channels), got {self.init_dim}")
        if self.hidden_dim % self.heads or self.hidden_dim % 2:
            raise ConfigError(f"hidden_dim ({self.hidden_dim}) must be even and a multiple of heads ({self.heads})")
        if not 0 <= self.point_threshold < 1:
            raise ConfigError(f"point_threshold must be in [0, 1), got {self.point_threshold}")
        if self.lgr_min_correspondences < 3:
            raise ConfigError("lgr_min_correspondences must be >= 3 (a rigid fit needs 3 points)")
        if self.circle_neg_margin <= self.circle_pos_margin:
            raise ConfigError("circle_neg_margin must be larger than circle_pos_margin")

    # What posdiffnet's pyramid and KPConv-FPN read from a configuration (they take any object with these).
    @property
    def patch_radius(self) -> float:
        return float("inf")  # patches are the point-to-node partition (model.node_partition), not balls

    @property
    def window_voxel(self) -> float:
        return 1e9  # posdiffnet's windows are unused here; one window holds everything


class GeoTransformer(LearnedMethod):
    name = "geotransformer"
    description = ("GeoTransformer (CVPR 2022): KPConv-FPN, geometric self-attention, superpoint matching, "
                   "Sinkhorn point matching, local-to-global registration.")
    Config = GeoTransformerConfig
    FORMAT = "regbench-geotransformer/1"
    WEIGHTS_DIR = Path(__file__).parent / "weights"
    SHIPPED = "geotransformer-mini.pt"
    libraries = ("torch", "scipy.spatial")

    def __init__(self, config: GeoTransformerConfig | None = None, threads: int = 1):
        super().__init__(config, threads)
        from ..nn.pyramid import PyramidCache, PyramidParams

        self._cache = PyramidCache()
        self._params = PyramidParams.from_config(self.config)

    def _network(self):
        from .model import GeoTransformerNet

        return GeoTransformerNet(self.config)

    def from_release(self, data: Any, origin: str) -> dict | None:
        """The authors' ``.pth.tar`` (a dict with its ``model`` state) as a checkpoint of this configuration."""
        from .release import checkpoint_from_release

        return checkpoint_from_release(data, self.config, self.FORMAT, origin)

    def _prepare(self, source: np.ndarray, target: np.ndarray, cached: bool = True):
        """Both clouds' voxel pyramids with the point-to-node patches (from the scan cache when ``cached``)."""
        from ..nn.pyramid import build_pyramid
        from .model import node_partition

        pyramid = self._cache.get if cached else build_pyramid
        return tuple(node_partition(pyramid(np.asarray(p, dtype=np.float64), self._params), self.config)
                     for p in (source, target))

    def training_losses(self, model, source: np.ndarray, target: np.ndarray, T_gt: np.ndarray) -> dict:
        """Overlap-aware circle loss on superpoints + Sinkhorn NLL on the points of sampled true patch pairs."""
        from .model import make_pair

        src, tgt = self._prepare(source, target)
        return model.losses(make_pair(src, tgt, self.config, self.device(model), np.asarray(T_gt, np.float64)))

    def estimate(self, model, source: np.ndarray, target: np.ndarray, prepared=None) -> Estimate:
        """Register with ``model`` (e.g. one being trained), from :meth:`prepare`'s pyramids when given."""
        import torch

        from .model import make_pair

        src, tgt = prepared if prepared is not None else self._prepare(source, target)
        with torch.inference_mode():
            T, facts = model(make_pair(src, tgt, self.config, self.device(model)))
        info: dict[str, Any] = {"preset": self.config.preset, "weights": self._weights,
                                "source_points": len(src.points[0]), "target_points": len(tgt.points[0]),
                                "source_superpoints": len(src.patches), "target_superpoints": len(tgt.patches),
                                "subsampled": bool(src.subsampled or tgt.subsampled), **facts}
        return Estimate(se3.make_T(T[:3, :3].cpu().numpy(), T[:3, 3].cpu().numpy()), info)
