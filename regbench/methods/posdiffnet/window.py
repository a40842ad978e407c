"""Window-level features: DGCNN (Wang et al. 2019) and a DCP-style self / cross attention on the window centres.

A window is a voxel of ``window_voxel`` metres over the patch centres. The DGCNN's input per window is its centre
(in window units) and the max-pool of its patches' features: the paper names the two networks but not their input,
and a centre alone says nothing about what a 10 m window contains.
"""

from __future__ import annotations

import torch
from torch import nn

from .batch import CloudTensors
from .graph import check_shape, knn_graph


class EdgeMLP(nn.Module):
    """Linear + LayerNorm + LeakyReLU(0.2) on edge features (..., C_in) -> (..., C_out)."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in, c_out), nn.LayerNorm(c_out), nn.LeakyReLU(0.2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class DGCNN(nn.Module):
    """DCP's DGCNN: one static kNN graph on the centres, four stacked edge convolutions each max-pooled, and a
    final point-wise layer on their concatenation (DCP's widths 64, 64, 128, 256 -> 512 are 1, 1, 2, 4 -> 8 x
    ``width``)."""

    def __init__(self, c_in: int, width: int, k: int):
        super().__init__()
        self.k = k
        dims = [width, width, 2 * width, 4 * width]
        self.convs = nn.ModuleList([EdgeMLP(2 * c_in, dims[0])] +
                                   [EdgeMLP(a, b) for a, b in zip(dims[:-1], dims[1:])])
        self.out = EdgeMLP(sum(dims), 8 * width)
        self.out_dim = 8 * width

    def forward(self, centres: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """(W, 3) centres and (W, C_in) features -> (W, 8 * width)."""
        check_shape("features", features, centres.shape[0], None)
        idx = knn_graph(centres, self.k)
        x = torch.cat([features[idx] - features[:, None], features[:, None].expand(-1, idx.shape[1], -1)], dim=-1)
        pooled = []
        for conv in self.convs:
            x = conv(x)
            pooled.append(x.max(dim=1).values)
        return self.out(torch.cat(pooled, dim=-1))


class DCPTransformer(nn.Module):
    """DCP's attention pointer: each cloud's self-attention encoding, then attention to the other cloud; the
    result is added to the input embedding (``src + phi(src, tgt)``)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ffn = nn.ModuleList([nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
                                  for _ in range(2)])
        self.norms = nn.ModuleList([nn.LayerNorm(dim) for _ in range(4)])

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norms[0](x + self.self_attn(x, x, x, need_weights=False)[0])
        return self.norms[1](x + self.ffn[0](x))

    def _attend(self, x: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        x = self.norms[2](x + self.cross_attn(x, memory, memory, need_weights=False)[0])
        return self.norms[3](x + self.ffn[1](x))

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Wa, D), (Wb, D) -> the two interacting embeddings, same shapes."""
        ea, eb = self._encode(a[None]), self._encode(b[None])
        return a + self._attend(ea, eb)[0], b + self._attend(eb, ea)[0]


class WindowEncoder(nn.Module):
    """Window features of both clouds from their patch features."""

    def __init__(self, patch_dim: int, width: int, k: int, heads: int, window_voxel: float):
        super().__init__()
        self.window_voxel = window_voxel
        self.dgcnn = DGCNN(3 + patch_dim, width, k)
        self.transformer = DCPTransformer(self.dgcnn.out_dim, heads)
        self.out_dim = self.dgcnn.out_dim

    def _embed(self, cloud: CloudTensors, patch_features: torch.Tensor) -> torch.Tensor:
        check_shape("patch_features", patch_features, cloud.patches.shape[0], None)
        num, dim = cloud.windows.shape[0], patch_features.shape[1]
        index = cloud.window_of_patch[:, None].expand(-1, dim)
        pooled = patch_features.new_zeros(num, dim).scatter_reduce(0, index, patch_features, "amax",
                                                                   include_self=False)
        centres = cloud.windows / self.window_voxel
        return self.dgcnn(centres, torch.cat([centres, pooled], dim=1))

    def forward(self, src: CloudTensors, tgt: CloudTensors, src_patch_features: torch.Tensor,
                tgt_patch_features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns window features (Ws, D) and (Wt, D)."""
        return self.transformer(self._embed(src, src_patch_features), self._embed(tgt, tgt_patch_features))
