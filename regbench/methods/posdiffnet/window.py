"""Window-level features: DGCNN (Wang et al. 2019) and a DCP-style self / cross attention on the window centres.

A window is a voxel of ``window_voxel`` metres over the patch centres. The DGCNN's input per window is its centre
(in window units) and the max-pool of its patches' features: the paper names the two networks but not their input,
and a centre alone says nothing about what a 10 m window contains.
"""

from __future__ import annotations

import torch
from torch import nn

from ..nn.batch import CloudTensors
from ..nn.edgeconv import DGCNN
from ..nn.graph import check_shape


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
