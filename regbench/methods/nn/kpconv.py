"""KPConv-FPN backbone in plain torch (Thomas et al. 2019, in GeoTransformer's KITTI layout).

Stage s (0-based) works on pyramid level s and outputs ``init_dim * 2**(s+1)`` channels; the decoder climbs
back to the fine level with nearest upsampling and skip connections. The last stage gives the patch-level
features (the released code: 2048-d at stage 5), the decoder the point-level ones (256-d at stage 2).

``released=True`` builds GeoTransformer's released layers, so that the authors' weights load and compute what they
computed: KPConv and unary layers with a bias, GroupNorm with 32 groups everywhere, and KPConv's normalisation by
the neighbours whose input features sum to more than zero (the released code's count; ours counts every real
neighbour).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .batch import CloudTensors
from .graph import check_shape, pad_row

SHADOW = 1e6  # coordinate of the padding point: far from every kernel point, so its influence is zero


def kernel_points(count: int, radius: float) -> torch.Tensor:
    """A deterministic kernel: the centre and ``count - 1`` points of a Fibonacci sphere at 2/3 of ``radius``.

    KPConv optimises its dispositions once and ships them; an even spread on a sphere is what that optimisation
    converges to for small kernels, and needs no file. Returns (count, 3).
    """
    n = count - 1
    i = torch.arange(n, dtype=torch.float64) + 0.5
    polar = torch.acos(1 - 2 * i / max(n, 1))
    azimuth = math.pi * (1 + 5**0.5) * i
    sphere = torch.stack([polar.sin() * azimuth.cos(), polar.sin() * azimuth.sin(), polar.cos()], dim=1)
    return torch.cat([torch.zeros(1, 3, dtype=torch.float64), sphere * radius * 2 / 3]).float()


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm over the points of one cloud (batch size is one pair: batch statistics would be meaningless)."""
    groups = next((g for g in (32, 16, 8, 4, 2) if channels % g == 0 and channels // g >= 2), 1)
    return nn.GroupNorm(groups, channels)


RELEASED_GROUPS = 32  # GeoTransformer's group_norm


class PointNorm(nn.Module):
    """``group_norm`` (or ``groups`` groups) applied to (N, C) point features."""

    def __init__(self, channels: int, groups: int | None = None):
        super().__init__()
        self.norm = group_norm(channels) if groups is None else nn.GroupNorm(groups, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x.t().unsqueeze(0)).squeeze(0).t()


class Unary(nn.Module):
    """Linear + GroupNorm (+ LeakyReLU) on (N, C_in) -> (N, C_out)."""

    def __init__(self, c_in: int, c_out: int, act: bool = True, released: bool = False):
        super().__init__()
        self.linear = nn.Linear(c_in, c_out, bias=released)
        self.norm = PointNorm(c_out, RELEASED_GROUPS if released else None)
        self.act = nn.LeakyReLU(0.1) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.linear(x)))


class KPConv(nn.Module):
    """Kernel point convolution with linear influence ``max(0, 1 - |y - k_m| / sigma)``."""

    def __init__(self, c_in: int, c_out: int, num_kernel: int, radius: float, sigma: float, released: bool = False):
        super().__init__()
        self.sigma = sigma
        self.released = released
        self.register_buffer("kernel", kernel_points(num_kernel, radius))
        self.weights = nn.Parameter(torch.empty(num_kernel, c_in, c_out))
        bound = math.sqrt(3.0 / (num_kernel * c_in))  # unit-variance output for unit-variance inputs
        nn.init.uniform_(self.weights, -bound, bound)
        self.bias = nn.Parameter(torch.zeros(c_out)) if released else None

    def forward(self, queries: torch.Tensor, supports: torch.Tensor, features: torch.Tensor,
                neighbors: torch.Tensor) -> torch.Tensor:
        """Convolve.

        Args:
            queries: (Q, 3) output points.
            supports: (S, 3) input points.
            features: (S, C_in) input features.
            neighbors: (Q, H) int64 into ``supports``, padded with S.

        Returns:
            (Q, C_out), normalised by each query's number of real neighbours.
        """
        check_shape("features", features, supports.shape[0], self.weights.shape[1])
        check_shape("neighbors", neighbors, queries.shape[0], None)
        offsets = pad_row(supports, SHADOW)[neighbors] - queries[:, None, :]  # (Q, H, 3)
        # |y - k|^2 expanded, so no (Q, H, K, 3) tensor is ever built
        sq = (offsets**2).sum(-1, keepdim=True) - 2 * offsets @ self.kernel.t() + (self.kernel**2).sum(-1)
        influence = torch.relu(1 - sq.clamp(min=0).sqrt() / self.sigma)  # (Q, H, K)
        gathered = pad_row(features)[neighbors]  # (Q, H, C_in)
        weighted = torch.einsum("qhk,qhc->qkc", influence, gathered)
        out = torch.einsum("qkc,kcd->qd", weighted, self.weights)
        counted = gathered.sum(-1) > 0 if self.released else neighbors < supports.shape[0]
        out = out / counted.sum(1, keepdim=True).clamp(min=1)
        return out if self.bias is None else out + self.bias


class ConvBlock(nn.Module):
    """KPConv + GroupNorm + LeakyReLU."""

    def __init__(self, c_in: int, c_out: int, num_kernel: int, radius: float, sigma: float, released: bool = False):
        super().__init__()
        self.conv = KPConv(c_in, c_out, num_kernel, radius, sigma, released)
        self.norm = PointNorm(c_out, RELEASED_GROUPS if released else None)

    def forward(self, queries, supports, features, neighbors) -> torch.Tensor:
        return nn.functional.leaky_relu(self.norm(self.conv(queries, supports, features, neighbors)), 0.1)


class ResidualBlock(nn.Module):
    """KPConv bottleneck with a shortcut; ``strided`` blocks go one pyramid level down (max-pooled shortcut)."""

    def __init__(self, c_in: int, c_out: int, num_kernel: int, radius: float, sigma: float, strided: bool = False,
                 released: bool = False):
        super().__init__()
        mid = max(c_out // 4, 1)
        self.strided = strided
        self.reduce = Unary(c_in, mid, released=released) if c_in != mid else nn.Identity()
        self.conv = ConvBlock(mid, mid, num_kernel, radius, sigma, released)
        self.expand = Unary(mid, c_out, act=False, released=released)
        self.shortcut = Unary(c_in, c_out, act=False, released=released) if c_in != c_out else nn.Identity()

    def forward(self, queries, supports, features, neighbors) -> torch.Tensor:
        x = self.expand(self.conv(queries, supports, self.reduce(features), neighbors))
        skip = pad_row(features)[neighbors].max(dim=1).values if self.strided else features
        return nn.functional.leaky_relu(x + self.shortcut(skip), 0.1)


class KPConvFPN(nn.Module):
    """The backbone: point-level and patch-level features of one cloud (``released``: see the module docstring)."""

    def __init__(self, config, released: bool = False):
        super().__init__()
        d0, stages, k = config.init_dim, config.num_stages, config.kernel_points
        radius = [config.kpconv_radius * config.voxel_size * 2**s for s in range(stages)]
        sigma = [config.kpconv_sigma * config.voxel_size * 2**s for s in range(stages)]
        width = [d0 * 2 ** (s + 1) for s in range(stages)]
        self.fine = config.fine_stage - 1
        r = released
        self.encoders = nn.ModuleList([nn.ModuleList([
            ConvBlock(1, d0, k, radius[0], sigma[0], r), ResidualBlock(d0, width[0], k, radius[0], sigma[0], released=r)])])
        for s in range(1, stages):
            self.encoders.append(nn.ModuleList([
                ResidualBlock(width[s - 1], width[s - 1], k, radius[s - 1], sigma[s - 1], strided=True, released=r),
                ResidualBlock(width[s - 1], width[s], k, radius[s], sigma[s], released=r),
                ResidualBlock(width[s], width[s], k, radius[s], sigma[s], released=r),
            ]))
        self.decoders = nn.ModuleDict({
            str(s): (nn.Linear(width[s + 1] + width[s], config.fine_dim) if s == self.fine
                     else Unary(width[s + 1] + width[s], width[s], released=r))
            for s in range(self.fine, stages - 1)
        })
        self.coarse_dim, self.fine_dim = width[-1], config.fine_dim

    def forward(self, cloud: CloudTensors) -> tuple[torch.Tensor, torch.Tensor]:
        """Features of one cloud.

        Returns:
            coarse (P, init_dim * 2**S) on the patch centres and fine (N_fine, fine_dim) on the fine level.
        """
        pts = cloud.points
        x = pts[0].new_ones(pts[0].shape[0], 1)
        skips = []
        for s, blocks in enumerate(self.encoders):
            for b, block in enumerate(blocks):
                if s > 0 and b == 0:
                    x = block(pts[s], pts[s - 1], x, cloud.subsampling[s - 1])
                else:
                    x = block(pts[s], pts[s], x, cloud.neighbors[s])
            skips.append(x)
        coarse = x
        for s in range(len(self.encoders) - 2, self.fine - 1, -1):
            x = self.decoders[str(s)](torch.cat([x[cloud.upsampling[s][:, 0]], skips[s]], dim=1))
        return coarse, x
