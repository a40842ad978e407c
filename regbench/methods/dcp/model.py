"""DCP-v2's network (Wang & Solomon, ICCV 2019, "Deep Closest Point"); equations in docs/learned-baselines.md.

    embedding   F_X = DGCNN(X), F_Y = DGCNN(Y)                      (regbench's DGCNN of nn/edgeconv.py)
    pointer     Phi_X = F_X + phi(F_X, F_Y),  Phi_Y = F_Y + phi(F_Y, F_X)
                phi(a, b) = Decoder(a, Encoder(b)): pre-norm transformer, shared by both directions
    soft map    m(x_i, Y) = softmax(Phi_Y Phi_{x_i}^T / sqrt(d));  y^_i = Y^T m(x_i, Y)
    SVD head    R, t = argmin sum_i |R x_i + t - y^_i|^2 (Kabsch, nn/lgr.weighted_svd)
    DCP-v1      no pointer: the released code's identity pointer returns its inputs, so Phi = F + F = 2 F
    loss        ||R^T R_gt - I||^2 + ||t - t_gt||^2 (means over the entries; the paper's weight decay
                is the optimiser's) [+ cycle_weight * cycle consistency of the Y -> X estimate]
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..nn.edgeconv import DGCNN
from ..nn.graph import check_shape
from ..nn.lgr import weighted_svd


class StdLayerNorm(nn.Module):
    """The released DCP's LayerNorm: weight * (x - mean) / (std + eps) + bias, with the unbiased std and eps
    outside the root (torch's LayerNorm divides by sqrt(biased variance + eps): 0.1 % apart at width 512)."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.weight, self.bias = nn.Parameter(torch.ones(dim)), nn.Parameter(torch.zeros(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.weight * (x - x.mean(-1, keepdim=True)) / (x.std(-1, keepdim=True) + self.eps) + self.bias


def layer_norm(dim: int, released: bool) -> nn.Module:
    return StdLayerNorm(dim) if released else nn.LayerNorm(dim)


class PreNormLayer(nn.Module):
    """One transformer block: pre-norm residual attention sublayers (self; and cross when ``memory``) and FFN."""

    def __init__(self, dim: int, heads: int, ff_dims: int, cross: bool, released: bool = False):
        super().__init__()
        self.attn = nn.ModuleList([nn.MultiheadAttention(dim, heads, batch_first=True)
                                   for _ in range(2 if cross else 1)])
        self.norms = nn.ModuleList([layer_norm(dim, released) for _ in range(len(self.attn) + 1)])
        self.ffn = nn.Sequential(nn.Linear(dim, ff_dims), nn.ReLU(), nn.Linear(ff_dims, dim))

    def forward(self, x: torch.Tensor, memory: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norms[0](x)
        x = x + self.attn[0](h, h, h, need_weights=False)[0]
        if memory is not None:
            h = self.norms[1](x)
            x = x + self.attn[1](h, memory, memory, need_weights=False)[0]
        return x + self.ffn(self.norms[-1](x))


class Transformer(nn.Module):
    """phi(a, b) = Decoder(a, Encoder(b)), each ``blocks`` layers and a final LayerNorm (DCP's EncoderDecoder)."""

    def __init__(self, dim: int, heads: int, ff_dims: int, blocks: int, released: bool = False):
        super().__init__()
        self.encoder = nn.ModuleList([PreNormLayer(dim, heads, ff_dims, False, released) for _ in range(blocks)])
        self.decoder = nn.ModuleList([PreNormLayer(dim, heads, ff_dims, True, released) for _ in range(blocks)])
        self.enc_norm, self.dec_norm = layer_norm(dim, released), layer_norm(dim, released)

    def phi(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        memory = b[None]
        for layer in self.encoder:
            memory = layer(memory)
        memory = self.enc_norm(memory)
        x = a[None]
        for layer in self.decoder:
            x = layer(x, memory)
        return self.dec_norm(x)[0]

    def forward(self, fx: torch.Tensor, fy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return fx + self.phi(fx, fy), fy + self.phi(fy, fx)


def _finite_grad(grad: torch.Tensor) -> torch.Tensor:
    # The SVD's backward is unbounded where singular values coincide (untrained soft maps collapse onto the
    # target's centroid); such a step's gradient is dropped instead of poisoning every weight with NaN.
    return torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)


class DCPNet(nn.Module):
    """DCP for one configuration (see :class:`~.method.DCPConfig`): v2 with ``pointer="transformer"``, v1 with
    ``pointer="identity"``; ``layers="released"`` builds the authors' layers (their weights load through
    :mod:`.release`)."""

    def __init__(self, config):
        super().__init__()
        self.config = config
        released = config.layers == "released"
        self.embed = DGCNN(3, config.emb_dims // 8, config.k, released=released)
        self.pointer = (Transformer(config.emb_dims, config.heads, config.ff_dims, config.blocks, released)
                        if config.pointer == "transformer" else None)

    def head(self, px: torch.Tensor, py: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Soft pointer and SVD: the (4, 4) float64 transform of ``x`` (N, 3) onto ``y`` (M, 3)."""
        scores = torch.softmax(px @ py.t() / math.sqrt(px.shape[1]), dim=1)  # (N, M)
        corr = scores @ y
        if corr.requires_grad:
            corr.register_hook(_finite_grad)
        T, _ = weighted_svd(x, corr, x.new_ones(x.shape[0]))
        return T

    def embeddings(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_shape("x", x, None, 3)
        check_shape("y", y, None, 3)
        fx, fy = self.embed(x, x), self.embed(y, y)
        if self.pointer is None:
            return fx + fx, fy + fy  # DCP-v1 as released (see the module docstring)
        return self.pointer(fx, fy)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Register ``x`` (N, 3) onto ``y`` (M, 3): T_xy (4, 4) float64, and the embeddings (N, d), (M, d)."""
        px, py = self.embeddings(x, y)
        return self.head(px, py, x, y), px, py

    def losses(self, x: torch.Tensor, y: torch.Tensor, T_gt: torch.Tensor, cycle_weight: float = 0.0) -> dict:
        T, px, py = self.forward(x, y)
        T_gt = T_gt.to(T.dtype)
        eye = torch.eye(3, dtype=T.dtype, device=T.device)
        rotation = ((T[:3, :3].t() @ T_gt[:3, :3] - eye) ** 2).mean()
        translation = ((T[:3, 3] - T_gt[:3, 3]) ** 2).mean()
        terms = {"rotation": rotation.float(), "translation": translation.float()}
        loss = rotation + translation
        if cycle_weight > 0:
            T_back = self.head(py, px, y, x)
            cycle = ((T_back[:3, :3] @ T[:3, :3] - eye) ** 2).mean() + \
                ((T_back[:3, :3].t() @ T_back[:3, 3] + T[:3, 3]) ** 2).mean()
            terms["cycle"] = cycle.float()
            loss = loss + cycle_weight * cycle
        terms["loss"] = loss.float()
        return terms
