"""GeoTransformer's network (Qin et al., CVPR 2022, "Geometric Transformer for Fast and Robust Point Cloud
Registration"); the equations and where each lives are in docs/learned-baselines.md.

    backbone     KPConv-FPN (nn/kpconv.py): superpoint features (last level) and dense point features; the
                 released layers run it once over both clouds (its GroupNorm statistics span the pair)
    patches      every dense point joins the patch of its nearest superpoint (point-to-node partition), at most
                 ``patch_points`` per patch, nearest first (:func:`node_partition`)
    embedding    r_ij = W_D g_D(rho_ij / sigma_d) + max_x W_A g_A(alpha^x_ijk / sigma_a)   (sinusoidal g)
    transformer  ``blocks`` x [geometric self-attention (e_ij = (x_i W_Q)(x_j W_K + r_ij W_R)^T / sqrt(d)),
                 feature cross-attention], each followed by a two-layer FFN with residual and LayerNorm
    matching     superpoints: dual-normalised exp(-||h_i - h_j||^2), top-k (nn/matching.py); points:
                 Sinkhorn with a dustbin on F_i F_j^T / sqrt(d), mutual top-k; LGR (nn/lgr.py)
    losses       overlap-aware circle loss on superpoints + NLL of the Sinkhorn assignment (nn/losses.py)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from ..nn import matching
from ..nn.batch import CloudTensors, stack_clouds
from ..nn.graph import check_shape, pad_row
from ..nn.kpconv import KPConvFPN
from ..nn.lgr import local_to_global
from ..nn.losses import circle_loss, point_ground_truth, sinkhorn_nll
from ..nn.pyramid import Pyramid
from ..nn.supervision import group_overlap, membership


def node_partition(pyramid: Pyramid, config) -> Pyramid:
    """``pyramid`` with ``patch_points`` (P, patch_points) re-made as GeoTransformer's point-to-node partition:
    each dense point belongs to its nearest superpoint only; a patch lists its points nearest first (padding
    N_fine). A superpoint without points has an all-padding row (it is masked out of matching)."""
    from scipy.spatial import cKDTree

    dense, nodes = pyramid.points[config.fine_stage - 1], pyramid.patches
    dist, owner = cKDTree(nodes).query(dense, k=1)
    owner = np.asarray(owner, dtype=np.int64).reshape(-1)
    order = np.lexsort((np.asarray(dist).reshape(-1), owner))  # by node, then by distance
    sorted_owner = owner[order]
    first = np.searchsorted(sorted_owner, sorted_owner, side="left")
    rank = np.arange(len(order)) - first
    keep = rank < config.patch_points
    table = np.full((len(nodes), config.patch_points), len(dense), dtype=np.int64)
    table[sorted_owner[keep], rank[keep]] = order[keep]
    return dataclasses.replace(pyramid, patch_points=table)


@dataclass
class PairTensors:
    """One pair for the network; ``T_gt`` / ``overlap`` (Ps, Pt) only for training."""

    src: CloudTensors
    tgt: CloudTensors
    T_gt: torch.Tensor | None = None
    overlap: torch.Tensor | None = None


def make_pair(src: Pyramid, tgt: Pyramid, config, device, T_gt: np.ndarray | None = None) -> PairTensors:
    """Tensors of a pair; with ``T_gt`` (source -> target) the superpoint overlaps of the circle loss."""
    pair = PairTensors(CloudTensors.from_pyramid(src, device), CloudTensors.from_pyramid(tgt, device))
    if T_gt is not None:
        fine = config.fine_stage - 1
        sp, tp = src.points[fine], tgt.points[fine]
        overlap = group_overlap(sp, membership(src.patch_points, len(sp)), tp, membership(tgt.patch_points, len(tp)),
                                T_gt, config.matching_radius)
        pair.T_gt = torch.as_tensor(T_gt, dtype=torch.float32, device=device)
        pair.overlap = torch.as_tensor(overlap, dtype=torch.float32, device=device)
    return pair


def sinusoid(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer-style sinusoidal embedding of every entry of ``x``: (...) -> (..., dim), sin / cos interleaved."""
    freq = torch.exp(torch.arange(0, dim, 2, dtype=x.dtype, device=x.device) * (-math.log(10000.0) / dim))
    angles = x[..., None] * freq
    return torch.stack([angles.sin(), angles.cos()], dim=-1).flatten(-2)


class GeometricStructureEmbedding(nn.Module):
    """The pairwise distance and triplet-angle embedding r_ij of the superpoints (N, 3) -> (N, N, hidden)."""

    def __init__(self, hidden: int, sigma_d: float, sigma_a: float, angle_k: int, reduction: str):
        super().__init__()
        self.hidden, self.sigma_d, self.angle_k, self.reduction = hidden, sigma_d, angle_k, reduction
        self.factor_a = 180.0 / (sigma_a * math.pi)  # angles in units of sigma_a degrees
        self.proj_d, self.proj_a = nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)

    @torch.no_grad()
    def indices(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """rho_ij / sigma_d (N, N) and alpha^x_ijk / sigma_a (N, N, k): the angle at p_i between the offset to
        its x-th nearest neighbour and the offset to p_j."""
        check_shape("points", points, None, 3)
        anchor = points[None, :] - points[:, None]  # (N, N, 3): p_j - p_i
        dist = anchor.norm(dim=-1)  # exact (cdist's expansion is off by ~1e-3 m at 100 m coordinates)
        k = min(self.angle_k, points.shape[0] - 1)
        knn = dist.topk(k + 1, dim=1, largest=False).indices[:, 1:]  # (N, k), itself excluded
        ref = points[knn] - points[:, None]  # (N, k, 3)
        ref, anchor = ref[:, None].expand(-1, points.shape[0], -1, -1), anchor[:, :, None].expand(-1, -1, k, -1)
        sin = torch.linalg.cross(ref, anchor, dim=-1).norm(dim=-1)
        cos = (ref * anchor).sum(-1)
        return dist / self.sigma_d, torch.atan2(sin, cos) * self.factor_a

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        d_index, a_index = self.indices(points)
        distances = self.proj_d(sinusoid(d_index, self.hidden))
        if a_index.shape[2] == 0:  # a single superpoint has no neighbour to measure angles against
            return distances
        angles = self.proj_a(sinusoid(a_index, self.hidden))
        return distances + (angles.max(dim=2).values if self.reduction == "max" else angles.mean(dim=2))


class FeedForward(nn.Module):
    """GeoTransformer's attention output: x + W2 ReLU(W1 x) (width 2d), then LayerNorm."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.net(x))


class AttentionLayer(nn.Module):
    """Multi-head attention of queries (N, d) over a memory (M, d), with the geometric term when ``geometric``:
    scores (q_i . k_j + q_i . W_R r_ij) / sqrt(d_h); then out-projection, residual, LayerNorm and the FFN."""

    def __init__(self, dim: int, heads: int, geometric: bool):
        super().__init__()
        self.heads, self.dh = heads, dim // heads
        self.q, self.k, self.v = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.p = nn.Linear(dim, dim) if geometric else None
        self.out, self.norm, self.ffn = nn.Linear(dim, dim), nn.LayerNorm(dim), FeedForward(dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        return x.view(*x.shape[:-1], self.heads, self.dh)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, geometry: torch.Tensor | None = None) -> torch.Tensor:
        q, k, v = self._split(self.q(x)), self._split(self.k(memory)), self._split(self.v(memory))  # (N, h, dh)
        scores = torch.einsum("nhc,mhc->hnm", q, k)
        if self.p is not None:
            check_shape("geometry", geometry, x.shape[0], memory.shape[0], x.shape[1])
            scores = scores + torch.einsum("nhc,nmhc->hnm", q, self._split(self.p(geometry)))
        attn = torch.softmax(scores / math.sqrt(self.dh), dim=-1)
        hidden = torch.einsum("hnm,mhc->nhc", attn, v).reshape(x.shape[0], -1)
        return self.ffn(self.norm(x + self.out(hidden)))


class GeometricTransformer(nn.Module):
    """in-projection, ``blocks`` x (geometric self-attention on each cloud, then cross-attention: the source
    attends to the target, then the target to the updated source; in the released layers the target goes first,
    as the authors' reference cloud does), out-projection."""

    def __init__(self, config, in_dim: int):
        super().__init__()
        d = config.hidden_dim
        self.target_first = config.layers == "released"
        self.embedding = GeometricStructureEmbedding(d, config.sigma_d, config.sigma_a, config.angle_k,
                                                     config.angle_reduction)
        self.in_proj, self.out_proj = nn.Linear(in_dim, d), nn.Linear(d, config.output_dim)
        self.layers = nn.ModuleList([AttentionLayer(d, config.heads, geometric=(i % 2 == 0))
                                     for i in range(2 * config.blocks)])

    def forward(self, ps: torch.Tensor, pt: torch.Tensor, fs: torch.Tensor, ft: torch.Tensor):
        rs, rt = self.embedding(ps), self.embedding(pt)
        fs, ft = self.in_proj(fs), self.in_proj(ft)
        for i in range(0, len(self.layers), 2):
            fs, ft = self.layers[i](fs, fs, rs), self.layers[i](ft, ft, rt)
            if self.target_first:
                ft = self.layers[i + 1](ft, fs)
                fs = self.layers[i + 1](fs, ft)
            else:
                fs = self.layers[i + 1](fs, ft)
                ft = self.layers[i + 1](ft, fs)
        return self.out_proj(fs), self.out_proj(ft)


class GeoTransformerNet(nn.Module):
    """GeoTransformer for one configuration (see :class:`~.method.GeoTransformerConfig`)."""

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.fine = config.fine_stage - 1
        self.backbone = KPConvFPN(config, released=config.layers == "released")
        self.transformer = GeometricTransformer(config, self.backbone.coarse_dim)
        self.sinkhorn = matching.Sinkhorn(config.sinkhorn_iters)

    def features(self, pair: PairTensors):
        """The backbone's superpoint and dense features: (Ps, D), (Ns, d'), (Pt, D), (Nt, d')."""
        if self.config.layers == "released":  # one backbone pass over both clouds, target first (their batch)
            (c, d), nc, nf = self.backbone(stack_clouds(pair.tgt, pair.src)), len(pair.tgt.patches), \
                len(pair.tgt.points[self.fine])
            ct, cs, dt, ds = c[:nc], c[nc:], d[:nf], d[nf:]
        else:
            (cs, ds), (ct, dt) = self.backbone(pair.src), self.backbone(pair.tgt)
        return cs, ds, ct, dt

    def encode(self, pair: PairTensors):
        """Superpoint features (Ps, d), (Pt, d) after the transformer and dense features (Ns, d'), (Nt, d')."""
        cs, ds, ct, dt = self.features(pair)
        fs, ft = self.transformer(pair.src.patches, pair.tgt.patches, cs, ct)
        return fs, ft, ds, dt

    def _match_points(self, pair: PairTensors, ds, dt, rows, cols):
        sf, sm = matching.patch_point_features(ds, pair.src.patch_points, rows)
        tf, tm = matching.patch_point_features(dt, pair.tgt.patch_points, cols)
        scores = sf @ tf.transpose(1, 2) / math.sqrt(sf.shape[-1])
        if self.config.layers == "released":  # their Sinkhorn has the target's points as rows (it starts with them)
            log_assign = self.sinkhorn(scores.transpose(1, 2), tm, sm).transpose(1, 2)
        else:
            log_assign = self.sinkhorn(scores, sm, tm)
        sp = pad_row(pair.src.points[self.fine])[pair.src.patch_points[rows]]
        tp = pad_row(pair.tgt.points[self.fine])[pair.tgt.patch_points[cols]]
        return sp, tp, sm, tm, log_assign

    def _has_points(self, cloud: CloudTensors) -> torch.Tensor:
        return (cloud.patch_points < cloud.points[self.fine].shape[0]).any(1)

    def _match_superpoints(self, pair: PairTensors, fs: torch.Tensor, ft: torch.Tensor):
        """The ``superpoint_matches`` best superpoint pairs (source rows, target cols) among those with points."""
        has_s, has_t = self._has_points(pair.src), self._has_points(pair.tgt)
        if self.config.layers != "released":
            scores = matching.dual_normalized_scores(fs, ft)
            return matching.topk_pairs(scores, self.config.superpoint_matches, has_s[:, None] & has_t[None, :])[:2]
        # the released code normalises over the superpoints with points only, target rows first
        keep_s, keep_t = torch.nonzero(has_s)[:, 0], torch.nonzero(has_t)[:, 0]
        t_rows, s_cols, _ = matching.topk_pairs(matching.dual_normalized_scores(ft[keep_t], fs[keep_s]),
                                                self.config.superpoint_matches)
        return keep_s[s_cols], keep_t[t_rows]

    def forward(self, pair: PairTensors) -> tuple[torch.Tensor, dict[str, Any]]:
        """Register the pair: the (4, 4) float64 transform of the source into the target, and facts."""
        c = self.config
        fs, ft, ds, dt = self.encode(pair)
        rows, cols = self._match_superpoints(pair, fs, ft)
        sp, tp, sm, tm, log_assign = self._match_points(pair, ds, dt, rows, cols)
        corr, probs = matching.mutual_topk(log_assign, sm, tm, c.point_topk, c.point_threshold)
        b, m, n = corr.shape
        src = sp[:, :, None].expand(b, m, n, 3).reshape(b, m * n, 3)
        tgt = tp[:, None].expand(b, m, n, 3).reshape(b, m * n, 3)
        result = local_to_global(src, tgt, (probs * corr).reshape(b, m * n), c.lgr_acceptance_radius,
                                 c.lgr_refine_steps, c.lgr_min_correspondences)
        info: dict[str, Any] = {"superpoint_pairs": int(b), "correspondences": result.correspondences,
                                "inliers": result.inliers, "lgr_candidates": result.candidates}
        if result.fallback:
            info["fallback"] = result.fallback
        return result.T, info

    def losses(self, pair: PairTensors) -> dict[str, torch.Tensor]:
        """circle (superpoints) + point (Sinkhorn NLL on up to ``train_patch_pairs`` sampled true pairs)."""
        c = self.config
        if pair.T_gt is None:
            raise ValueError("losses() needs a pair with ground truth (make_pair(..., T_gt=...))")
        fs, ft, ds, dt = self.encode(pair)
        terms = {"circle": circle_loss(fs, ft, pair.overlap, c.circle_pos_margin, c.circle_neg_margin,
                                       c.circle_log_scale, c.circle_pos_overlap)}
        rows, cols = torch.nonzero(pair.overlap > c.circle_pos_overlap, as_tuple=True)
        if rows.numel() > c.train_patch_pairs:  # GeoTransformer samples them; torch's stream is seeded per step
            pick = torch.randperm(rows.numel(), device=rows.device)[:c.train_patch_pairs]
            rows, cols = rows[pick], cols[pick]
        if rows.numel() == 0:  # no overlap: nothing to match, but keep the term in the graph
            terms["point"] = 0.0 * ds.sum() + 0.0 * dt.sum() + 0.0 * self.sinkhorn.alpha
        else:
            sp, tp, sm, tm, log_assign = self._match_points(pair, ds, dt, rows, cols)
            positives = point_ground_truth(sp, tp, sm, tm, pair.T_gt, c.matching_radius)
            terms["point"] = sinkhorn_nll(log_assign, positives, sm, tm)
        terms["loss"] = terms["circle"] + terms["point"]
        return terms
