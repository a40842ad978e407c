"""The assembled network: backbone -> windows -> Beltrami diffusion -> transformer -> matching -> LGR.

    encode:   KPConv-FPN features of both clouds; window features (DGCNN + DCP attention) on the window centres;
              Beltrami diffusion of [features, positions] at the patch and the point level; the feature-position
              transformer on the patch embeddings of the two clouds together.
    forward:  inference: windows (Top-K, radius outlier removal) -> patches (dual-normalised Top-K, inside kept
              windows) -> points (Sinkhorn, mutual top-k) -> local-to-global registration -> T.
    losses:   training: circle loss on patches (and windows), NLL on the Sinkhorn of ground-truth patch pairs,
              balanced by learnable weights; a train step is ``model.losses(batch)["loss"].backward()``.

Ablation switches (config): ``beltrami``, ``transformer_ode``, ``graph_learner``, ``rewiring``, ``use_windows``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from ..nn import matching
from ..nn.batch import CloudTensors, PairBatch
from ..nn.geometric import GeometricTransformer
from ..nn.graph import pad_row
from ..nn.kpconv import KPConvFPN
from ..nn.lgr import local_to_global
from ..nn.losses import BalancedLoss, circle_loss, point_ground_truth, sinkhorn_nll
from .beltrami import BeltramiDiffusion, seed_positions
from .transformer import FeaturePositionTransformer
from .window import WindowEncoder


@dataclass
class Encoded:
    """Embeddings of a pair: patches (P, d), points (N_fine, d'), windows (W, D) or None."""

    patch_src: torch.Tensor
    patch_tgt: torch.Tensor
    point_src: torch.Tensor
    point_tgt: torch.Tensor
    window_src: torch.Tensor | None
    window_tgt: torch.Tensor | None


@dataclass
class PointMatches:
    """Point matching inside B patch pairs: patch points (B, m, 3) / (B, n, 3), masks, Sinkhorn log assignment."""

    src_points: torch.Tensor
    tgt_points: torch.Tensor
    src_mask: torch.Tensor
    tgt_mask: torch.Tensor
    log_assign: torch.Tensor


class PosDiffNetModel(nn.Module):
    """PosDiffNet for one configuration (see :class:`~.config.PosDiffNetConfig`)."""

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.fine = config.fine_stage - 1
        self.backbone = KPConvFPN(config)
        # diffusion_width=patch: project the coarse features to d first (windows and diffusion see d);
        # diffusion_width=backbone (released): diffuse the backbone's features, the transformer projects to d
        project_first = config.diffusion_width == "patch"
        self.diffusion_dim = config.patch_dim if project_first else self.backbone.coarse_dim
        self.patch_proj = (nn.Linear(self.backbone.coarse_dim, config.patch_dim)
                           if project_first or config.use_windows else None)
        self.windows = WindowEncoder(config.patch_dim, config.window_width, config.window_k, config.window_heads,
                                     config.window_voxel) if config.use_windows else None
        self.patch_diffusion = BeltramiDiffusion(self.diffusion_dim, config) if config.beltrami else None
        self.point_diffusion = BeltramiDiffusion(config.fine_dim, config) if config.beltrami else None
        self.transformer = self._transformer(config)
        self.sinkhorn = matching.Sinkhorn(config.sinkhorn_iters)
        terms = ("patch", "point") + (("window",) if config.use_windows and config.window_loss else ())
        self.balance = BalancedLoss(terms, learnable=config.loss_balance == "learned")

    def _transformer(self, config) -> nn.Module | None:
        """The patch transformer of ``transformer_kind``: the feature-position ODE transformer, GeoTransformer's
        geometric transformer (behind a projection from the diffusion width) or none (a projection at most)."""
        if config.transformer_kind == "fp":
            return FeaturePositionTransformer(config.patch_dim, config, in_dim=self.diffusion_dim)
        self.transformer_proj = (nn.Linear(self.diffusion_dim, config.patch_dim)
                                 if self.diffusion_dim != config.patch_dim else None)
        if config.transformer_kind == "geometric":
            return GeometricTransformer(config.patch_dim, config.transformer_hidden, config.heads, config.ffn_hidden,
                                        config.transformer_layers)
        return None

    def _transform(self, fs, es, ft, et, batch: PairBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """The transformer stage on the diffused patch embeddings of both clouds: output features (P, d)."""
        if self.config.position_embedding == "coordinates":  # "w/o Beltrami embedding": undiffused positions
            es = seed_positions(batch.src.patches, es.shape[1], self.config.position_scale)
            et = seed_positions(batch.tgt.patches, et.shape[1], self.config.position_scale)
        if isinstance(self.transformer, FeaturePositionTransformer):
            fs, _, ft, _ = self.transformer(fs, es, ft, et, batch.src.patches, batch.tgt.patches)
            return fs, ft
        if self.transformer_proj is not None:
            fs, ft = self.transformer_proj(fs), self.transformer_proj(ft)
        if self.transformer is None:
            return fs, ft
        return self.transformer(fs, batch.src.patches, ft, batch.tgt.patches)

    def _diffuse(self, diffusion: BeltramiDiffusion | None, features: torch.Tensor,
                 points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if diffusion is None:  # no diffusion: the coordinate embedding goes on as it is
            return features, seed_positions(points, features.shape[1], self.config.position_scale)
        return diffusion(features, points)

    def encode(self, batch: PairBatch, taps: dict[str, torch.Tensor] | None = None, points: bool = True) -> Encoded:
        """All embeddings of the pair; ``taps``, when given, receives the source cloud's features before and after
        each module (``patch_in`` / ``patch_diffused`` / ``patch_out``, ``point_in`` / ``point_out``). Without
        ``points`` the point embeddings are the backbone's, not yet diffused (see :meth:`_point_features`)."""
        src, tgt = batch.src, batch.tgt
        (coarse_s, fine_s), (coarse_t, fine_t) = self.backbone(src), self.backbone(tgt)
        if self.patch_proj is not None:
            hs, ht = self.patch_proj(coarse_s), self.patch_proj(coarse_t)
        ws, wt = self.windows(src, tgt, hs, ht) if self.windows is not None else (None, None)
        if self.config.diffusion_width == "backbone":
            hs, ht = coarse_s, coarse_t
        fs, es = self._diffuse(self.patch_diffusion, hs, src.patches)
        ft, et = self._diffuse(self.patch_diffusion, ht, tgt.patches)
        if taps is not None:
            taps.update(patch_in=hs, patch_diffused=fs)
        fs, ft = self._transform(fs, es, ft, et, batch)
        if not points:
            return Encoded(fs, ft, fine_s, fine_t, ws, wt)
        ps, pt = self._point_features(fine_s, src), self._point_features(fine_t, tgt)
        if taps is not None:
            taps.update(patch_out=fs, point_in=fine_s, point_out=ps)
        return Encoded(fs, ft, ps, pt, ws, wt)

    def _point_features(self, features: torch.Tensor, cloud: CloudTensors,
                        patches: torch.Tensor | None = None) -> torch.Tensor:
        """The point-level embeddings (N_fine, d') of one cloud from its backbone features; with ``patches``, only
        those of the points of these patches are guaranteed (the others may be NaN: the matching reads none)."""
        if self.point_diffusion is None:
            return features
        rows = None
        if patches is not None:
            index = cloud.patch_points[patches].unique()
            rows = index[index < features.shape[0]]
        return self.point_diffusion(features, cloud.points[self.fine], rows)[0]

    def match_points(self, enc: Encoded, batch: PairBatch, rows: torch.Tensor, cols: torch.Tensor) -> PointMatches:
        """Sinkhorn point matching inside the patch pairs (rows[b], cols[b])."""
        sf, sm = matching.patch_point_features(enc.point_src, batch.src.patch_points, rows)
        tf, tm = matching.patch_point_features(enc.point_tgt, batch.tgt.patch_points, cols)
        log_assign = self.sinkhorn(matching.point_scores(sf, tf, self.config.sinkhorn_temperature), sm, tm)
        sp = pad_row(batch.src.points[self.fine])[batch.src.patch_points[rows]]
        tp = pad_row(batch.tgt.points[self.fine])[batch.tgt.patch_points[cols]]
        return PointMatches(sp, tp, sm, tm, log_assign)

    def ode_evaluations(self) -> dict[str, int]:
        """How often each ODE function has been evaluated so far (both clouds, both levels)."""
        beltrami = sum(d.func.evaluations for d in (self.patch_diffusion, self.point_diffusion) if d is not None)
        funcs = self.transformer.funcs if isinstance(self.transformer, FeaturePositionTransformer) else ()
        return {"beltrami": beltrami, "transformer": sum(f.evaluations for f in funcs)}

    def _has_points(self, cloud: CloudTensors) -> torch.Tensor:
        """(P,) bool: the patch holds at least one fine point."""
        return (cloud.patch_points < cloud.points[self.fine].shape[0]).any(1)

    def _patch_mask(self, enc: Encoded, batch: PairBatch, info: dict[str, Any]) -> torch.Tensor:
        """(Ps, Pt) patch pairs allowed: both patches hold points, and (with windows) their windows matched."""
        c = self.config
        mask = self._has_points(batch.src)[:, None] & self._has_points(batch.tgt)[None, :]
        if enc.window_src is None:
            return mask
        scores = matching.dual_normalized_scores(enc.window_src, enc.window_tgt)
        rows, cols, _ = matching.topk_pairs(scores, c.window_topk)
        keep = matching.radius_outlier_filter(batch.src.windows[rows], batch.tgt.windows[cols],
                                              c.window_outlier_radius, c.window_outlier_min_neighbors)
        info["window_pairs"] = int(keep.sum())
        allowed = mask & matching.window_patch_mask(batch.src, batch.tgt, rows[keep], cols[keep])
        return allowed if allowed.any() else mask

    def forward(self, batch: PairBatch) -> tuple[torch.Tensor, dict[str, Any]]:
        """Register the pair: the (4, 4) float64 transform mapping the source into the target, and facts."""
        c = self.config
        before = self.ode_evaluations()
        enc = self.encode(batch, points=False)
        info: dict[str, Any] = {f"{k}_evaluations": 0 for k in before}
        mask = self._patch_mask(enc, batch, info)
        scores = matching.dual_normalized_scores(enc.patch_src, enc.patch_tgt)
        rows, cols, _ = matching.topk_pairs(scores, c.patch_topk, mask)
        # the point diffusion after the patch matching, so that it can skip the points no chosen patch holds
        enc.point_src = self._point_features(enc.point_src, batch.src, rows)
        enc.point_tgt = self._point_features(enc.point_tgt, batch.tgt, cols)
        info.update({f"{k}_evaluations": v - before[k] for k, v in self.ode_evaluations().items()})
        pm = self.match_points(enc, batch, rows, cols)
        corr, probs = matching.mutual_topk(pm.log_assign, pm.src_mask, pm.tgt_mask, c.point_topk, c.point_threshold)
        b, m, n = corr.shape
        src = pm.src_points[:, :, None].expand(b, m, n, 3).reshape(b, m * n, 3)
        tgt = pm.tgt_points[:, None].expand(b, m, n, 3).reshape(b, m * n, 3)
        result = local_to_global(src, tgt, (probs * corr).reshape(b, m * n), c.lgr_acceptance_radius,
                                 c.lgr_refine_steps, c.lgr_min_correspondences)
        info.update(patch_pairs=int(b), correspondences=result.correspondences, inliers=result.inliers,
                    lgr_candidates=result.candidates)
        if result.fallback:
            info["fallback"] = result.fallback
        return result.T, info

    def _training_pairs(self, overlap: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The patch pairs whose points enter the NLL: the ``train_patch_pairs`` largest ground-truth overlaps, or
        (``train_patch_sampling=random``, released) that many drawn without replacement among the pairs
        overlapping more than ``circle_pos_overlap`` (torch's generator: the trainer seeds it per step)."""
        c = self.config
        if c.train_patch_sampling == "top":
            rows, cols, _ = matching.topk_pairs(overlap, c.train_patch_pairs, overlap > 0)
            return rows, cols
        rows, cols = torch.nonzero(overlap > c.circle_pos_overlap, as_tuple=True)
        if rows.numel() > c.train_patch_pairs:
            pick = torch.randperm(rows.numel(), device=rows.device)[:c.train_patch_pairs]
            rows, cols = rows[pick], cols[pick]
        return rows, cols

    def losses(self, batch: PairBatch) -> dict[str, torch.Tensor]:
        """The training losses of one pair with ground truth; ``["loss"]`` is the balanced total."""
        c, gt = self.config, batch.gt
        if gt is None:
            raise ValueError("losses() needs a batch with ground truth (make_batch(..., T_gt=...))")
        enc = self.encode(batch)
        circle = dict(pos_margin=c.circle_pos_margin, neg_margin=c.circle_neg_margin,
                      log_scale=c.circle_log_scale, pos_overlap=c.circle_pos_overlap)
        terms = {"patch": circle_loss(enc.patch_src, enc.patch_tgt, gt.patch_overlap, **circle)}
        if "window" in self.balance.weights:
            terms["window"] = circle_loss(enc.window_src, enc.window_tgt, gt.window_overlap, **circle)
        rows, cols = self._training_pairs(gt.patch_overlap)
        if rows.numel() == 0:  # no overlap at all: nothing to match, but keep the term in the graph
            terms["point"] = 0.0 * enc.point_src.sum() + 0.0 * self.sinkhorn.alpha
        else:
            pm = self.match_points(enc, batch, rows, cols)
            positives = point_ground_truth(pm.src_points, pm.tgt_points, pm.src_mask, pm.tgt_mask, gt.T_gt,
                                           c.point_pos_radius)
            terms["point"] = sinkhorn_nll(pm.log_assign, positives, pm.src_mask, pm.tgt_mask)
        terms["loss"] = self.balance(terms)
        return terms

