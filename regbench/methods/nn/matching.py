"""Hierarchical matching: windows, then patches, then points (the paper's "Hierarchical matching").

- Windows and patches: the dual-normalised exponential feature distance (eq. w_matrix)
  ``w_ij = exp(-2 d_ij^2) / (sum_j exp(-d_ij^2) * sum_i exp(-d_ij^2))`` on unit features, then Top-K.
- Windows are also filtered by radius outlier removal; patch pairs must lie in a kept window pair.
- Points: cosine similarity of the point features of a patch pair, Sinkhorn with dustbins (SuperGlue), then
  mutual top-k with a probability threshold.
"""

from __future__ import annotations

import torch
from torch import nn

from .batch import CloudTensors
from .graph import check_shape, pad_row

NEG = -1e12  # a finite "minus infinity": masked log-scores stay NaN-free through logsumexp


def dual_normalized_scores(fa: torch.Tensor, fb: torch.Tensor) -> torch.Tensor:
    """The paper's w_ij for features (M, d) and (N, d), L2-normalised first. Returns (M, N) in (0, 1]."""
    check_shape("fb", fb, None, fa.shape[1])
    fa, fb = nn.functional.normalize(fa, dim=1), nn.functional.normalize(fb, dim=1)
    neg_sq = -(2 - 2 * fa @ fb.t()).clamp(min=0)  # -||a - b||^2 for unit vectors
    log_w = 2 * neg_sq - neg_sq.logsumexp(dim=1, keepdim=True) - neg_sq.logsumexp(dim=0, keepdim=True)
    return log_w.exp()


def topk_pairs(scores: torch.Tensor, k: int, mask: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
    """The ``k`` largest entries of an (M, N) score matrix (only where ``mask``), largest first.

    Returns:
        rows (K,), cols (K,) int64 and their scores (K,), K = min(k, number of allowed entries).
    """
    flat = scores.reshape(-1) if mask is None else scores.masked_fill(~mask, float("-inf")).reshape(-1)
    allowed = flat.numel() if mask is None else int(mask.sum())
    values, index = flat.topk(min(k, allowed))
    return index // scores.shape[1], index % scores.shape[1], values


def radius_outlier_filter(src: torch.Tensor, tgt: torch.Tensor, radius: float, min_neighbors: int) -> torch.Tensor:
    """Keep the correspondences (K, 3) <-> (K, 3) whose source and target points each have at least
    ``min_neighbors`` other selected points within ``radius`` (radius outlier removal on both sides).

    Returns a (K,) bool mask; all True when the filter would leave nothing (a lone cluster is better than none).
    """
    check_shape("tgt", tgt, src.shape[0], 3)

    def dense(points: torch.Tensor) -> torch.Tensor:
        return ((torch.cdist(points, points) < radius).sum(1) - 1) >= min_neighbors

    keep = dense(src) & dense(tgt)
    return keep if keep.any() else torch.ones_like(keep)


def window_patch_mask(src: CloudTensors, tgt: CloudTensors, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """(Ps, Pt) bool: patch pair (i, j) lies in a kept window correspondence (rows[l], cols[l])."""
    pairs = torch.zeros(src.windows.shape[0], tgt.windows.shape[0], dtype=torch.bool, device=rows.device)
    pairs[rows, cols] = True
    return pairs[src.window_of_patch][:, tgt.window_of_patch]


def patch_point_features(features: torch.Tensor, patch_points: torch.Tensor, patches: torch.Tensor) -> tuple:
    """Gather the point features of chosen patches.

    Args:
        features: (N, d') point features; ``patch_points`` (P, n) padded with N; ``patches`` (B,) patch indices.

    Returns:
        (B, n, d') features (zeros at padding) and the (B, n) bool mask of real points.
    """
    index = patch_points[patches]
    return pad_row(features)[index], index < features.shape[0]


class Sinkhorn(nn.Module):
    """Log-domain optimal transport with a learnable dustbin score (SuperGlue), masked for padded points."""

    def __init__(self, iterations: int):
        super().__init__()
        self.iterations = iterations
        self.alpha = nn.Parameter(torch.tensor(1.0))

    def forward(self, scores: torch.Tensor, row_mask: torch.Tensor, col_mask: torch.Tensor) -> torch.Tensor:
        """(B, m, n) scores with (B, m), (B, n) masks -> (B, m + 1, n + 1) log assignment (last row / column:
        dustbins). Every batch entry needs at least one real row and column."""
        check_shape("row_mask", row_mask, scores.shape[0], scores.shape[1])
        check_shape("col_mask", col_mask, scores.shape[0], scores.shape[2])
        b, m, n = scores.shape
        padded = torch.cat([torch.cat([scores, self.alpha.expand(b, m, 1)], 2), self.alpha.expand(b, 1, n + 1)], 1)
        rows = torch.cat([row_mask, row_mask.new_ones(b, 1)], 1)
        cols = torch.cat([col_mask, col_mask.new_ones(b, 1)], 1)
        padded = padded.masked_fill(~(rows[:, :, None] & cols[:, None, :]), NEG)
        num_rows, num_cols = row_mask.sum(1).to(scores.dtype), col_mask.sum(1).to(scores.dtype)
        norm = -(num_rows + num_cols).log()  # (B,)
        log_mu = torch.cat([norm[:, None].expand(b, m), (num_cols.log() + norm)[:, None]], 1).masked_fill(~rows, NEG)
        log_nu = torch.cat([norm[:, None].expand(b, n), (num_rows.log() + norm)[:, None]], 1).masked_fill(~cols, NEG)
        u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
        for _ in range(self.iterations):
            u = log_mu - (padded + v[:, None, :]).logsumexp(dim=2)
            v = log_nu - (padded + u[:, :, None]).logsumexp(dim=1)
        return padded + u[:, :, None] + v[:, None, :] - norm[:, None, None]


def point_scores(src_feats: torch.Tensor, tgt_feats: torch.Tensor, temperature: float) -> torch.Tensor:
    """Cosine similarities (B, m, n) of point features (B, m, d') and (B, n, d'), divided by ``temperature``."""
    src_feats, tgt_feats = nn.functional.normalize(src_feats, dim=-1), nn.functional.normalize(tgt_feats, dim=-1)
    return src_feats @ tgt_feats.transpose(1, 2) / temperature


def mutual_topk(log_assign: torch.Tensor, row_mask: torch.Tensor, col_mask: torch.Tensor, k: int,
                threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Point correspondences from a Sinkhorn log assignment (B, m + 1, n + 1), dustbins dropped.

    A pair is kept when it is among the top-k of its row and of its column and its probability exceeds
    ``threshold``. Returns the (B, m, n) bool mask and the probabilities (B, m, n).
    """
    probs = log_assign[:, :-1, :-1].exp() * (row_mask[:, :, None] & col_mask[:, None, :])
    k_row, k_col = min(k, probs.shape[2]), min(k, probs.shape[1])
    row_top = probs >= probs.topk(k_row, dim=2).values[:, :, -1:]
    col_top = probs >= probs.topk(k_col, dim=1).values[:, -1:, :]
    return row_top & col_top & (probs > threshold), probs
