"""Edge convolution (Wang et al., "Dynamic Graph CNN for Learning on Point Clouds", 2019) as DCP uses it: the
DGCNN embedding of PosDiffNet's windows and of DCP."""

from __future__ import annotations

import torch
from torch import nn

from .graph import check_shape, knn_graph


class EdgeMLP(nn.Module):
    """Linear + LayerNorm + LeakyReLU(0.2) on edge features (..., C_in) -> (..., C_out)."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in, c_out), nn.LayerNorm(c_out), nn.LeakyReLU(0.2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ChannelBatchNorm(nn.BatchNorm1d):
    """BatchNorm over the last dimension of (..., C) features: DCP's BatchNorm2d on (B, C, N, k) maps, whose
    statistics are taken over every point and edge, i.e. over all the leading dimensions here."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class EdgeBNMLP(nn.Module):
    """The released DCP's layer: 1x1 convolution without bias (a Linear) + BatchNorm + ReLU, (..., C_in) ->
    (..., C_out)."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in, c_out, bias=False), ChannelBatchNorm(c_out), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class DGCNN(nn.Module):
    """DCP's DGCNN: one static kNN graph on the centres, four stacked edge convolutions each max-pooled, and a
    final point-wise layer on their concatenation (DCP's widths 64, 64, 128, 256 -> 512 are 1, 1, 2, 4 -> 8 x
    ``width``).

    ``released=True`` is the layout of the authors' DCP code: layers :class:`EdgeBNMLP` and edge features
    cat(neighbour, centre); the default uses :class:`EdgeMLP` on cat(neighbour - centre, centre).
    """

    def __init__(self, c_in: int, width: int, k: int, released: bool = False):
        super().__init__()
        self.k = k
        self.offset = not released
        layer = EdgeBNMLP if released else EdgeMLP
        dims = [width, width, 2 * width, 4 * width]
        self.convs = nn.ModuleList([layer(2 * c_in, dims[0])] +
                                   [layer(a, b) for a, b in zip(dims[:-1], dims[1:])])
        self.out = layer(sum(dims), 8 * width)
        self.out_dim = 8 * width

    def forward(self, centres: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """(W, 3) centres and (W, C_in) features -> (W, 8 * width)."""
        check_shape("features", features, centres.shape[0], None)
        idx = knn_graph(centres, self.k)
        centre = features[:, None].expand(-1, idx.shape[1], -1)
        x = torch.cat([features[idx] - centre if self.offset else features[idx], centre], dim=-1)
        pooled = []
        for conv in self.convs:
            x = conv(x)
            pooled.append(x.max(dim=1).values)
        return self.out(torch.cat(pooled, dim=-1))
