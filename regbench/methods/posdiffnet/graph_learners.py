"""The graph learner f_BND of the Beltrami diffusion: (N, s) state on a kNN graph -> (N, s) derivative.

``dgcnn`` is the released code's (one EdgeConv hop, [2s -> s] and [3s -> s] with BatchNorm + ReLU: with s = 2d =
512 the paper's [1024, 512] and [1536, 512]); ``edgeconv`` is ours (two EdgeConv hops, [2s -> h] and
[2h + s -> s], LayerNorm inside, no output activation: the ``mini`` preset and its shipped weights); ``gat``,
``attnknn`` and ``pointpn`` are the graph learners of its ablation table (GAT, self-attention over the kNN,
Point-PN), each two layers s -> h -> s.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..nn.graph import check_shape


def edge_linear(linear: nn.Linear, x: torch.Tensor, graph: torch.Tensor,
                centre_extra: torch.Tensor | None = None) -> torch.Tensor:
    """``linear(cat(x_j - x_i, x_i[, extra_i]))`` on every edge (i, j), without building the concatenation.

    The weight splits as [W_a | W_b | W_c], so the result is ``W_a x_j + (W_b - W_a) x_i + W_c extra_i + b``:
    the same function as DGCNN's edge features, but the (N, k, 2C) edge tensor is never materialised.

    Args:
        linear: maps 2C (+ E) -> C_out.
        x: (N, C) node features; ``graph`` (N, k) neighbour indices; ``centre_extra`` (N, E) or None.

    Returns:
        (N, k, C_out).
    """
    neighbour, centre = _edge_terms(linear, x, centre_extra)
    if _grad_free(neighbour, centre):  # the gathered copy is ours: add in place (the same sums)
        return gather_rows(neighbour, graph).add_(centre[:, None])
    return neighbour[graph] + centre[:, None]


def edge_linear_max(linear: nn.Linear, x: torch.Tensor, graph: torch.Tensor,
                    centre_extra: torch.Tensor | None = None) -> torch.Tensor:
    """``edge_linear(...).max(dim=1).values``, bit for bit, without the (N, k, C_out) sum: the centre term is the
    same for all of a node's edges and rounding is monotonic, so max_j fl(n_j + c) = fl(max_j n_j + c)."""
    neighbour, centre = _edge_terms(linear, x, centre_extra)
    return max_over_edges(gather_rows(neighbour, graph)) + centre


def gather_rows(x: torch.Tensor, graph: torch.Tensor) -> torch.Tensor:
    """``x[graph]``: (N, C) rows at (M, k) indices -> (M, k, C). Without autograd by ``index_select``: the same
    copy in about half the time on the CPU (with autograd, indexing as before: its backward sums in its order)."""
    if not _grad_free(x):
        return x[graph]
    return x.index_select(0, graph.reshape(-1)).view(*graph.shape, x.shape[1])


def max_over_edges(x: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """``x.max(dim).values``. Without autograd it is ``amax``: the same values (the maximum of the same
    elements), but ``max`` also computes the argmax, by a scalar loop about 15 times slower on the CPU. With
    autograd it stays ``max``, whose gradient goes to one maximum where ``amax`` would share it among ties."""
    if torch.is_grad_enabled() and x.requires_grad:
        return x.max(dim=dim).values
    return x.amax(dim=dim)


def _grad_free(*tensors: torch.Tensor) -> bool:
    """True when no gradient is being recorded through ``tensors``."""
    return not torch.is_grad_enabled() or not any(t.requires_grad for t in tensors)


def _edge_terms(linear: nn.Linear, x: torch.Tensor, centre_extra: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """The per-node neighbour term W_a x and centre term (W_b - W_a) x [+ W_c extra] + b of an edge linear."""
    c = x.shape[1]
    w = linear.weight
    check_shape("linear.weight", w, None, 2 * c + (0 if centre_extra is None else centre_extra.shape[1]))
    neighbour = x @ w[:, :c].t()
    centre = x @ (w[:, c:2 * c] - w[:, :c]).t() + linear.bias
    if centre_extra is not None:
        centre = centre + centre_extra @ w[:, 2 * c:].t()
    return neighbour, centre


class EdgeConvLearner(nn.Module):
    """Two EdgeConv layers (Wang et al. 2019) with max aggregation; the second also sees the input state."""

    def __init__(self, state: int, hidden: int):
        super().__init__()
        self.first = nn.Linear(2 * state, hidden)
        self.norm = nn.LayerNorm(hidden)
        self.second = nn.Linear(2 * hidden + state, state)

    def forward(self, z: torch.Tensor, graph: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        edges = self.norm(edge_linear(self.first, z, graph))
        if _grad_free(edges):  # leaky ReLU is non-decreasing, so max_j lrelu(e_j) = lrelu(max_j e_j) exactly
            h = nn.functional.leaky_relu(edges.amax(dim=1), 0.2)
        else:
            h = nn.functional.leaky_relu(edges, 0.2).max(dim=1).values
        return edge_linear_max(self.second, h, graph, centre_extra=z)

    def forward_rows(self, z: torch.Tensor, graph_of, rows: torch.Tensor) -> torch.Tensor:
        """``forward(z, graph, ...)`` at the nodes ``rows`` only (inference): the same values there, NaN elsewhere.

        The second hop reads the first hop's output at the neighbours of ``rows``, so the graph is built for
        ``rows`` and their neighbours only (``graph_of(index)``: the kNN rows of those nodes). Per-node terms are
        computed for all nodes as in :meth:`forward` (the same matrix products), edge terms only where needed.
        """
        n = z.shape[0]
        near = graph_of(rows)
        support = torch.unique(torch.cat([rows, near.reshape(-1)]))
        graph = near.new_empty((n, near.shape[1]))  # rows outside ``support`` are never read
        graph[rows] = near
        extra = support[~torch.isin(support, rows)]
        graph[extra] = graph_of(extra)
        neighbour, centre = _edge_terms(self.first, z, None)
        edges = self.norm(gather_rows(neighbour, graph[support]).add_(centre[support, None]))
        h = z.new_zeros((n, self.first.out_features))
        h[support] = nn.functional.leaky_relu(edges.amax(dim=1), 0.2)
        neighbour, centre = _edge_terms(self.second, h, z)
        out = z.new_full((n, self.second.out_features), float("nan"))
        out[rows] = gather_rows(neighbour, graph[rows]).amax(dim=1) + centre[rows]
        return out


class DGCNNLearner(nn.Module):
    """The released f_BND: one EdgeConv hop on cat(z_j, z_i), then a pointwise layer, BatchNorm + ReLU after both.

    With e_ij = [z_j, z_i] (2s): x1_i = max_j ReLU(BN(W1 e_ij)) (s), x0_i = max_j e_ij = [max_j z_j, z_i] (2s),
    dz_i/dt = ReLU(BN(W2 [x0_i, x1_i])) (3s -> s). With s = 2d = 512 these are the paper's [1024, 512] and
    [1536, 512]. The derivative is non-negative (the final ReLU), as released. The hidden width is the state width
    (``hidden`` is ignored, as in the released code). BatchNorm normalises over the edges / nodes of the cloud.
    """

    def __init__(self, state: int, hidden: int = 0):
        super().__init__()
        self.first = nn.Linear(2 * state, state, bias=False)
        self.norm1 = nn.BatchNorm1d(state)
        self.second = nn.Linear(3 * state, state, bias=False)
        self.norm2 = nn.BatchNorm1d(state)

    def forward(self, z: torch.Tensor, graph: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        s = z.shape[1]
        w = self.first.weight  # W1 [z_j, z_i] = W_a z_j + W_b z_i, without building the (N, k, 2s) tensor
        edges = (z @ w[:, :s].t())[graph] + (z @ w[:, s:].t())[:, None]
        n, k, _ = edges.shape
        x1 = max_over_edges(torch.relu(self.norm1(edges.reshape(n * k, s))).reshape(n, k, s))
        x0 = torch.cat([max_over_edges(gather_rows(z, graph)), z], dim=1)
        return torch.relu(self.norm2(self.second(torch.cat([x0, x1], dim=1))))


class GATLayer(nn.Module):
    """Graph attention (Velickovic et al. 2018) over the kNN neighbourhood: (N, C_in) -> (N, heads * C_out)."""

    def __init__(self, c_in: int, c_out: int, heads: int):
        super().__init__()
        self.heads, self.c_out = heads, c_out
        self.linear = nn.Linear(c_in, heads * c_out, bias=False)
        self.att_src = nn.Parameter(torch.randn(heads, c_out) / math.sqrt(c_out))
        self.att_dst = nn.Parameter(torch.randn(heads, c_out) / math.sqrt(c_out))

    def forward(self, x: torch.Tensor, graph: torch.Tensor) -> torch.Tensor:
        h = self.linear(x).view(-1, self.heads, self.c_out)
        logits = (h * self.att_dst).sum(-1)[:, None] + (h * self.att_src).sum(-1)[graph]  # (N, k, heads)
        alpha = torch.softmax(nn.functional.leaky_relu(logits, 0.2), dim=1)
        return (alpha[..., None] * h[graph]).sum(1).reshape(x.shape[0], -1)


class GATLearner(nn.Module):
    """Two GAT layers: four heads concatenated to ``hidden``, then one head back to the state width."""

    def __init__(self, state: int, hidden: int, heads: int = 4):
        super().__init__()
        self.first = GATLayer(state, hidden // heads, heads)
        self.second = GATLayer(hidden // heads * heads, state, 1)

    def forward(self, z: torch.Tensor, graph: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        return self.second(nn.functional.elu(self.first(z, graph)), graph)


class KNNAttention(nn.Module):
    """Scaled dot-product attention of each node over its kNN neighbourhood (CoFiNet-style local attention)."""

    def __init__(self, c_in: int, c_out: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, c_out // heads
        self.qkv = nn.Linear(c_in, 3 * heads * self.dh)
        self.out = nn.Linear(heads * self.dh, c_out)

    def forward(self, x: torch.Tensor, graph: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(x).view(x.shape[0], 3, self.heads, self.dh).unbind(1)
        logits = (q[:, None] * k[graph]).sum(-1) / math.sqrt(self.dh)  # (N, k, heads)
        alpha = torch.softmax(logits, dim=1)
        return self.out((alpha[..., None] * v[graph]).sum(1).reshape(x.shape[0], -1))


class AttnKNNLearner(nn.Module):
    """Two kNN self-attention layers, s -> h -> s."""

    def __init__(self, state: int, hidden: int, heads: int = 4):
        super().__init__()
        self.first = KNNAttention(state, hidden, heads)
        self.norm = nn.LayerNorm(hidden)
        self.second = KNNAttention(hidden, state, heads if state % heads == 0 else 1)

    def forward(self, z: torch.Tensor, graph: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        return self.second(nn.functional.leaky_relu(self.norm(self.first(z, graph)), 0.2), graph)


def trig_encoding(offsets: torch.Tensor, width: int, alpha: float = 1000.0, beta: float = 100.0) -> torch.Tensor:
    """Point-NN's non-parametric trigonometric encoding of 3-D offsets (..., 3) -> (..., width):
    sin / cos(beta * x / alpha^(i / F)), with Point-NN's alpha = 1000 and beta = 100."""
    per_axis = math.ceil(width / 6)
    freqs = beta * alpha ** (-torch.arange(per_axis, dtype=offsets.dtype, device=offsets.device) / per_axis)
    angles = offsets[..., None] * freqs  # (..., 3, F)
    return torch.cat([angles.sin(), angles.cos()], dim=-1).flatten(-2)[..., :width]


class PointPNLearner(nn.Module):
    """Point-PN (Zhang et al. 2023): edge features weighted by a trigonometric encoding of the neighbour's offset,
    ``(x + PE) * PE``, max + mean pooled, then a linear layer. The offsets are those of the first three positional
    channels, the ones seeded with the coordinates, normalised by their standard deviation over the cloud's
    neighbourhoods as Point-NN does. Not replicated: Point-PN's residual blocks (one layer each way here)."""

    def __init__(self, state: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.first = nn.Linear(2 * state, hidden)
        self.norm = nn.LayerNorm(hidden)
        self.second = nn.Linear(hidden, state)

    def forward(self, z: torch.Tensor, graph: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        xyz = positions[:, :3]
        offsets = xyz[graph] - xyz[:, None]
        pe = trig_encoding(offsets / (offsets.std() + 1e-5), self.hidden)
        x = (edge_linear(self.first, z, graph) + pe) * pe
        x = nn.functional.leaky_relu(self.norm(max_over_edges(x) + x.mean(dim=1)), 0.2)
        return self.second(x)


def make_learner(name: str, state: int, hidden: int) -> nn.Module:
    """The graph learner called ``name`` for an (N, state) diffusion state."""
    learners = {"edgeconv": EdgeConvLearner, "dgcnn": DGCNNLearner, "gat": GATLearner, "attnknn": AttnKNNLearner,
                "pointpn": PointPNLearner}
    return learners[name](state, hidden)
