"""Beltrami neural diffusion with positional rewiring (the paper's eq. GRAPH_pde_BND).

The state is Z = [H, I] (N, 2d): features and position embeddings. Its dynamics dZ/dt = f_BND(Z) is a graph
learner on the kNN graph of the *positional half* I(t), rebuilt at every evaluation of the ODE function (the
rewiring: as the positions diffuse, the neighbourhoods follow them). I(0) = alpha * [x, y, z, 0, ..., 0], the
coordinates written into the first three channels as in the released code; with ``rewiring="feature"`` (the
original Beltrami diffusion, BLEND) I(0) = alpha * W H is learnt from the features instead.
Integrating over [0, T_f] gives [F, E] = [H(T_f), I(T_f)].
"""

from __future__ import annotations

import torch
from torch import nn

from ..nn.graph import check_shape, knn_graph
from .graph_learners import make_learner
from .ode import ODESettings, State, integrate


def seed_positions(points: torch.Tensor, dim: int, scale: float) -> torch.Tensor:
    """The coordinate position embedding: (N, 3) points -> (N, dim) ``scale * [x, y, z, 0, ...]``."""
    check_shape("points", points, None, 3)
    return scale * torch.cat([points, points.new_zeros(points.shape[0], dim - 3)], dim=1)


class BeltramiFunc(nn.Module):
    """The ODE function: ``f_BND`` on the kNN graph of the positional half of the state.

    ``evaluations`` and ``graph_builds`` count the calls, so a test (or a profile) can see the rewiring happen.
    """

    def __init__(self, dim: int, learner: nn.Module, k: int, include_self: bool = True):
        super().__init__()
        self.dim, self.k, self.learner, self.include_self = dim, k, learner, include_self
        self.evaluations = 0
        self.graph_builds = 0
        # set by BeltramiDiffusion: evaluation number ``restricted_at`` is needed at the nodes ``rows`` only
        self.rows: torch.Tensor | None = None
        self.restricted_at = 0

    def forward(self, t: torch.Tensor, state: State) -> State:
        (z,) = state
        positions = z[:, self.dim:]
        self.graph_builds += 1
        self.evaluations += 1
        if self.rows is not None and self.evaluations == self.restricted_at:
            return (self.learner.forward_rows(z, lambda index: knn_graph(positions, self.k, self.include_self, index),
                                              self.rows),)
        graph = knn_graph(positions, self.k, self.include_self)
        return (self.learner(z, graph, positions),)


class BeltramiDiffusion(nn.Module):
    """[H, x] -> [F, E] for one cloud at one level (patches or points)."""

    def __init__(self, dim: int, config):
        super().__init__()
        self.dim, self.scale, self.t_end = dim, config.position_scale, config.beltrami_time
        self.settings = ODESettings.from_config(config)
        self.position_encoder = nn.Linear(dim, dim) if config.rewiring == "feature" else None
        self.func = BeltramiFunc(dim, make_learner(config.graph_learner, 2 * dim, config.edge_hidden), config.knn_k,
                                 config.knn_self)

    def initial_positions(self, features: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """I(0): (N, d) from the coordinates (positional rewiring) or from the features (original rewiring)."""
        if self.position_encoder is not None:
            return self.scale * self.position_encoder(features)
        return seed_positions(points, self.dim, self.scale)

    def forward(self, features: torch.Tensor, points: torch.Tensor,
                rows: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Diffuse.

        Args:
            features: (N, d) H, from the backbone.
            points: (N, 3) coordinates of the nodes.
            rows: (M,) the nodes whose embeddings will be read, or None (all). Inference with Euler steps then
                evaluates the last step's derivative at those nodes only (its graph and edges only there and at
                their neighbours): the embeddings of ``rows`` are the same, the others NaN.

        Returns:
            F (N, d) and E (N, d): the feature and position embeddings at T_f.
        """
        check_shape("features", features, points.shape[0], self.dim)
        z0 = torch.cat([features, self.initial_positions(features, points)], dim=1)
        steps = self._euler_steps(z0) if rows is not None else 0
        if not steps:
            (z,) = integrate(self.func, (z0,), self.t_end, self.settings)
            return z[:, :self.dim], z[:, self.dim:]
        first = self.func.evaluations
        self.func.rows, self.func.restricted_at = rows, first + steps
        try:
            (z,) = integrate(self.func, (z0,), self.t_end, self.settings)
        finally:
            self.func.rows = None
        if self.func.evaluations != first + steps:  # not torchdiffeq's grid as foreseen: do it all again, in full
            (z,) = integrate(self.func, (z0,), self.t_end, self.settings)
        return z[:, :self.dim], z[:, self.dim:]

    def _euler_steps(self, z0: torch.Tensor) -> int:
        """The Euler steps of an inference over [0, T_f] (torchdiffeq's grid: ceil(T / step) in the state's
        dtype), or 0 where the last derivative is needed everywhere (another solver, autograd, a learner without
        ``forward_rows``)."""
        if self.settings.method != "euler" or torch.is_grad_enabled() or not hasattr(self.func.learner,
                                                                                      "forward_rows"):
            return 0
        t = torch.tensor([0.0, self.t_end], dtype=z0.dtype)
        return int(torch.ceil((t[1] - t[0]) / self.settings.step + 1).item()) - 1
