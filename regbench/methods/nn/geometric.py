"""GeoTransformer's geometric structure embedding and geometric self-attention (Qin et al., CVPR 2022).

For the paper's ablation rows "w/ geometric (positional) embedding" (``position_embedding=geometric``: this
embedding replaces the position term of the feature-position self-attention) and "w/ geometric transformer"
(``transformer_kind=geometric``: GeoTransformer's self / cross attention stack replaces the feature-position
transformer). Written from the GeoTransformer paper:

    r_ij = r^D_ij W^D + max_x r^A_ijx W^A
    r^D_ij = sinusoid(||p_i - p_j|| / sigma_d),  r^A_ijx = sinusoid(angle(p_x - p_i, p_j - p_i) / sigma_a * 180/pi)

over the ``angle_k`` nearest neighbours x of p_i, and the self-attention logits
e_ij = (x_i W^Q)(x_j W^K + r_ij W^R)^T / sqrt(d_head). GeoTransformer's KITTI values: sigma_d = 4.8 m,
sigma_a = 15 degrees, k = 3, max reduction. The embedding is (N, N, d): fine for the few hundred patches of a
pair, not meant for points.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .graph import knn_graph


def sinusoid(x: torch.Tensor, dim: int) -> torch.Tensor:
    """The transformer's sinusoidal embedding of a scalar tensor (...) -> (..., dim) (dim even)."""
    freqs = torch.exp(torch.arange(0, dim, 2, dtype=x.dtype, device=x.device) * (-math.log(10000.0) / dim))
    angles = x[..., None] * freqs
    return torch.stack([angles.sin(), angles.cos()], dim=-1).flatten(-2)


class GeometricStructureEmbedding(nn.Module):
    """(N, 3) node positions -> (N, N, dim) pairwise geometric embedding r_ij."""

    def __init__(self, dim: int, sigma_d: float = 4.8, sigma_a: float = 15.0, angle_k: int = 3):
        super().__init__()
        self.dim, self.sigma_d, self.sigma_a, self.angle_k = dim, sigma_d, sigma_a, angle_k
        self.distance = nn.Linear(dim, dim)
        self.angle = nn.Linear(dim, dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        n = points.shape[0]
        diff = points[None, :] - points[:, None]  # (N, N, 3): p_j - p_i
        emb = self.distance(sinusoid(diff.norm(dim=-1) / self.sigma_d, self.dim))
        if n > 1:
            nbrs = knn_graph(points, self.angle_k, include_self=False)  # (N, k)
            anchor = points[nbrs] - points[:, None]  # (N, k, 3): p_x - p_i
            cross = torch.linalg.cross(anchor[:, None].expand(n, n, -1, 3), diff[:, :, None].expand(n, n, -1, 3))
            dots = (anchor[:, None] * diff[:, :, None]).sum(-1)  # (N, N, k)
            angles = torch.atan2(cross.norm(dim=-1), dots) * (180.0 / math.pi)
            emb = emb + self.angle(sinusoid(angles / self.sigma_a, self.dim)).max(dim=2).values
        return emb


class GeometricAttention(nn.Module):
    """Multi-head attention with GeoTransformer's relative geometric term: (N, d) -> (N, d)."""

    def __init__(self, dim: int, hidden: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.q, self.k, self.v, self.r = (nn.Linear(dim, hidden) for _ in range(4))
        self.out = nn.Linear(hidden, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        return x.view(*x.shape[:-1], self.heads, self.dh)

    def forward(self, x: torch.Tensor, embedding: torch.Tensor, extra_logits: torch.Tensor | None = None
                ) -> torch.Tensor:
        """Self-attention of ``x`` (N, d) with the embedding (N, N, d); ``extra_logits`` (heads, N, N) is added."""
        q, k, v = (self._split(f(x)).transpose(0, 1) for f in (self.q, self.k, self.v))  # (heads, N, dh)
        r = self._split(self.r(embedding)).permute(2, 0, 1, 3)  # (heads, N, N, dh)
        logits = q @ k.transpose(1, 2) + (q[:, :, None] * r).sum(-1)
        if extra_logits is not None:
            logits = logits + extra_logits
        attn = torch.softmax(logits / math.sqrt(self.dh), dim=-1)
        return self.out((attn @ v).transpose(0, 1).reshape(x.shape[0], -1))


class PlainAttention(nn.Module):
    """Multi-head cross-attention of (Nq, d) queries over (Nk, d) keys / values (torch's own)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)

    def forward(self, query: torch.Tensor, key: torch.Tensor) -> torch.Tensor:
        out, _ = self.attn(query[None], key[None], key[None], need_weights=False)
        return out[0]


class GeometricTransformer(nn.Module):
    """GeoTransformer's interleaved stack: ``layers`` x (geometric self-attention, cross-attention), each followed
    by a residual LayerNorm and a residual FFN + LayerNorm (GeoTransformer's AttentionOutput)."""

    def __init__(self, dim: int, hidden: int, heads: int, ffn_hidden: int, layers: int):
        super().__init__()
        self.embedding = GeometricStructureEmbedding(dim)
        self.self_attn = nn.ModuleList([GeometricAttention(dim, hidden, heads) for _ in range(layers)])
        self.cross_attn = nn.ModuleList([PlainAttention(dim, heads) for _ in range(layers)])
        blocks = 2 * layers
        self.norms = nn.ModuleList([nn.LayerNorm(dim) for _ in range(2 * blocks)])
        self.ffns = nn.ModuleList([nn.Sequential(nn.Linear(dim, ffn_hidden), nn.ReLU(), nn.Linear(ffn_hidden, dim))
                                   for _ in range(blocks)])

    def _output(self, block: int, x: torch.Tensor, update: torch.Tensor) -> torch.Tensor:
        x = self.norms[2 * block](x + update)
        return self.norms[2 * block + 1](x + self.ffns[block](x))

    def forward(self, fu: torch.Tensor, pu: torch.Tensor, fv: torch.Tensor, pv: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Features (N_U, d), (N_V, d) with patch positions (N_U, 3), (N_V, 3) -> updated features."""
        ru, rv = self.embedding(pu), self.embedding(pv)
        for layer, (self_attn, cross_attn) in enumerate(zip(self.self_attn, self.cross_attn)):
            fu, fv = (self._output(2 * layer, fu, self_attn(fu, ru)),
                      self._output(2 * layer, fv, self_attn(fv, rv)))
            fu, fv = (self._output(2 * layer + 1, fu, cross_attn(fu, fv)),
                      self._output(2 * layer + 1, fv, cross_attn(fv, fu)))
        return fu, fv
