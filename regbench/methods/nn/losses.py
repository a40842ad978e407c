"""Training losses: overlap-aware circle loss (GeoTransformer), Sinkhorn NLL (SuperGlue), learnable balancing.

The paper's total is ``L = exp(-w) L_patch + w + exp(-r) L_point + r`` with learnable w, r (Kendall-style
uncertainty weighting); :class:`BalancedLoss` does that for any set of named terms (the window circle loss is a
third term here), or keeps the weights fixed at 0 as the released code does. Every term is computed from
non-detached network outputs, so each carries gradient. The released code adds a third term, an MSE between the
LGR-transformed point correspondences and their partners, computed under ``no_grad``: it changes no gradient
(only the logged total), so it is left out.
"""

from __future__ import annotations

import torch
from torch import nn

from .graph import check_shape


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over ``mask``; zero (still in the graph) when the mask is empty."""
    return (values * mask).sum() / mask.sum().clamp(min=1)


def circle_loss(fa: torch.Tensor, fb: torch.Tensor, overlaps: torch.Tensor, pos_margin: float, neg_margin: float,
                log_scale: float, pos_overlap: float) -> torch.Tensor:
    """Overlap-aware circle loss on (M, d), (N, d) features with ground-truth overlaps (M, N).

    Positives overlap more than ``pos_overlap`` and are weighted by sqrt(overlap); negatives do not overlap at
    all. The optimum of a positive distance is ``pos_margin``, of a negative ``neg_margin`` (GeoTransformer's
    choice of optimum = margin). Averaged over the rows and the columns that have both a positive and a negative.
    """
    check_shape("overlaps", overlaps, fa.shape[0], fb.shape[0])
    fa, fb = nn.functional.normalize(fa, dim=1), nn.functional.normalize(fb, dim=1)
    dist = (2 - 2 * fa @ fb.t()).clamp(min=1e-12).sqrt()
    pos, neg = overlaps > pos_overlap, overlaps == 0
    with torch.no_grad():  # circle-loss weights are re-weighting factors, not paths for the gradient
        pos_w = torch.relu(dist - 1e5 * (~pos) - pos_margin) * (overlaps * pos).sqrt()
        neg_w = torch.relu(neg_margin - (dist + 1e5 * (~neg)))
    pos_logits = log_scale * (dist - pos_margin) * pos_w
    neg_logits = log_scale * (neg_margin - dist) * neg_w
    total = 0.0
    for dim in (1, 0):
        loss = nn.functional.softplus(pos_logits.logsumexp(dim) + neg_logits.logsumexp(dim)) / log_scale
        total = total + _masked_mean(loss, pos.any(dim) & neg.any(dim))
    return total / 2


def point_ground_truth(src: torch.Tensor, tgt: torch.Tensor, src_mask: torch.Tensor, tgt_mask: torch.Tensor,
                       T_gt: torch.Tensor, radius: float) -> torch.Tensor:
    """(B, m, n) bool: source point i of patch pair b lands within ``radius`` of target point j under T_gt.

    Args: src (B, m, 3), tgt (B, n, 3) patch points with their masks (B, m), (B, n); T_gt (4, 4).
    """
    moved = src @ T_gt[:3, :3].t() + T_gt[:3, 3]
    return (torch.cdist(moved, tgt) < radius) & src_mask[:, :, None] & tgt_mask[:, None, :]


def sinkhorn_nll(log_assign: torch.Tensor, positives: torch.Tensor, src_mask: torch.Tensor,
                 tgt_mask: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of the ground-truth assignment under a Sinkhorn log assignment (B, m+1, n+1).

    Matched points go to their partner; real points without a partner go to the dustbin.
    """
    b, m, n = positives.shape
    check_shape("log_assign", log_assign, b, m + 1, n + 1)
    target = torch.zeros_like(log_assign, dtype=torch.bool)
    target[:, :m, :n] = positives
    target[:, :m, n] = src_mask & ~positives.any(2)
    target[:, m, :n] = tgt_mask & ~positives.any(1)
    return _masked_mean(-log_assign, target)


class BalancedLoss(nn.Module):
    """``sum_k exp(-s_k) L_k + s_k`` with an s_k per named term (initialised to 0), learnable as in the paper's
    text or fixed at 0 (``learnable=False``, the released code: a plain sum)."""

    def __init__(self, names: tuple[str, ...], learnable: bool = True):
        super().__init__()
        self.weights = nn.ParameterDict({name: nn.Parameter(torch.zeros(()), requires_grad=learnable)
                                         for name in names})

    def forward(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        return sum(torch.exp(-self.weights[k]) * terms[k] + self.weights[k] for k in self.weights)
