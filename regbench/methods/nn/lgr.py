"""Weighted SVD (Kabsch with the reflection fix) and local-to-global registration (GeoTransformer's LGR).

Everything here runs in float64: the answer is a 4x4 transform that the harness checks for rigidity.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .graph import check_shape

EPS = 1e-9
VOTE_CHUNK = 64  # candidate transforms scored at once: bounds the vote tensor to 64 x C x 3 doubles


def transform(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (..., 4, 4) transforms to (..., N, 3) points."""
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def weighted_svd(src: torch.Tensor, tgt: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rigid T minimising sum_i w_i |T src_i - tgt_i|^2 (Kabsch / weighted Procrustes).

    Args:
        src: (..., N, 3) source points; ``tgt`` (..., N, 3) their targets; ``weights`` (..., N) >= 0.

    Returns:
        T (..., 4, 4) float64 and ``ok`` (...,) bool. Where the rotation is not determined the fallback is
        explicit and ``ok`` is False: weights summing to ~0 give the identity; points on a line or a single point
        (second singular value ~0) give the translation between the weighted centroids. A proper rotation is
        forced (det = +1) by flipping the last singular vector when the SVD returns a reflection.
    """
    check_shape("tgt", tgt, *src.shape)
    check_shape("weights", weights, *src.shape[:-1])
    src, tgt, weights = src.double(), tgt.double(), weights.double().clamp(min=0)
    total = weights.sum(-1)
    w = weights / total.clamp(min=EPS)[..., None]
    cs, ct = (w[..., None] * src).sum(-2), (w[..., None] * tgt).sum(-2)
    H = (src - cs[..., None, :]).transpose(-1, -2) @ (w[..., None] * (tgt - ct[..., None, :]))
    U, S, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    flip = torch.ones_like(S)
    flip[..., 2] = torch.sign(torch.det(V @ U.transpose(-1, -2)))
    flip[..., 2] = torch.where(flip[..., 2] == 0, torch.ones_like(flip[..., 2]), flip[..., 2])
    R = V @ torch.diag_embed(flip) @ U.transpose(-1, -2)
    has_weight = total > EPS
    determined = S[..., 1] > EPS * S[..., 0].clamp(min=EPS)
    ok = has_weight & determined
    eye = torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R)
    R = torch.where(ok[..., None, None], R, eye)
    t = ct - (R @ cs[..., None])[..., 0]
    t = torch.where(has_weight[..., None], t, torch.zeros_like(t))
    T = torch.eye(4, dtype=R.dtype, device=R.device).repeat(*R.shape[:-2], 1, 1)
    T[..., :3, :3], T[..., :3, 3] = R, t
    return T, ok


@dataclass
class LGRResult:
    """The estimate and how it was reached."""

    T: torch.Tensor  # (4, 4) float64
    inliers: int  # correspondences within the acceptance radius of T
    correspondences: int
    candidates: int  # patch pairs with enough correspondences for a local transform
    fallback: str  # "" when LGR ran; otherwise what was done instead


def local_to_global(src: torch.Tensor, tgt: torch.Tensor, weights: torch.Tensor, acceptance_radius: float,
                    refine_steps: int, min_correspondences: int = 3) -> LGRResult:
    """Local-to-global registration over the point correspondences of B patch pairs.

    Each patch pair proposes its own weighted-SVD transform (local); the one with the most inliers among *all*
    correspondences wins (global); it is then refined ``refine_steps`` times by weighted SVD on its inliers.
    Every refinement re-estimates T from the original source points (the released code re-transformed the
    source cumulatively inside this loop, so each step composed a correction onto points already moved).

    Args:
        src: (B, C, 3) source points of each patch pair's correspondences; ``tgt`` (B, C, 3) their targets.
        weights: (B, C) correspondence confidences, 0 for padding.
        acceptance_radius: inlier distance in metres.
        refine_steps: global refinement iterations.
        min_correspondences: a patch pair with fewer proposes nothing.
    """
    check_shape("tgt", tgt, *src.shape)
    check_shape("weights", weights, *src.shape[:2])
    src, tgt, weights = src.double(), tgt.double(), weights.double()
    counts = (weights > 0).sum(1)
    flat_src, flat_tgt, flat_w = src.reshape(-1, 3), tgt.reshape(-1, 3), weights.reshape(-1)
    real = flat_w > 0
    flat_src, flat_tgt, flat_w = flat_src[real], flat_tgt[real], flat_w[real]
    total = int(real.sum())
    eye = torch.eye(4, dtype=torch.float64, device=src.device)
    if total < 3:
        return LGRResult(eye, 0, total, 0, "identity: fewer than 3 correspondences")

    def inliers_of(T: torch.Tensor) -> torch.Tensor:  # (..., 4, 4) -> (..., C) bool
        return (transform(T, flat_src) - flat_tgt).norm(dim=-1) < acceptance_radius

    local, ok = weighted_svd(src, tgt, weights)
    ok &= counts >= min_correspondences
    fallback = ""
    if ok.any():
        candidates = local[ok]
        votes = torch.cat([inliers_of(chunk).sum(1) for chunk in candidates.split(VOTE_CHUNK)])
        T = candidates[votes.argmax()]
    else:
        T, global_ok = weighted_svd(flat_src, flat_tgt, flat_w)
        fallback = "global weighted SVD: no patch pair had enough correspondences"
        if not global_ok:
            return LGRResult(T, int(inliers_of(T).sum()), total, 0, fallback + "; degenerate, translation only")
    for _ in range(refine_steps):
        mask = inliers_of(T)
        refined, refined_ok = weighted_svd(flat_src, flat_tgt, flat_w * mask)
        if not refined_ok:
            break
        T = refined
    return LGRResult(T, int(inliers_of(T).sum()), total, int(ok.sum()), fallback)
