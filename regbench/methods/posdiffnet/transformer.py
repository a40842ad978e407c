"""The feature-position transformer as a neural ODE (the paper's section "Feature-Position Transformer").

The state of the pair is (F^U, E^U, F^V, E^V); its dynamics (eq. transformer_ode) are

    dF^U/dt = f_sc^{UV}(F^U),   dE^U/dt = f_fc(E^U)      (and the same for V with U and V swapped)

with, per head i (eq. f_s_att_w and the cross-attention equation), F and E layer-normalised first:

    f_s_att(F^U) = || softmax( (F^U W^sq)(F^U W^sk)^T / sqrt(d^s) + (F^U W^seq)(E^U W^sek)^T / sqrt(d^e) ) F^U W^sv .W^s
    f_s_ate(F^U) = the standard transformer output block (residual, LayerNorm, FFN, LayerNorm) on f_s_att(F^U)
    f_c_att(F^U) = || softmax( (n(f_s_att(F^U)) W^cq)(f_s_ate(F^V) W^ck)^T / sqrt(d^c)
                                + (E^U W^ceq)(E^V W^cek)^T / sqrt(d^e) ) f_s_ate(F^V) W^cv  . W^c
    f_sc(F^U)    = y + FFN(LN(y)),  y = f_s_att(F^U) + f_c_att(F^U)      ("combine", left open by the paper)

Note the paper's own asymmetries, kept: the self-attention's position term pairs *features* (query side) with
positions (key side); the cross-attention's query is the normalised self-attention output, its keys and values
the other cloud's output block. The U and V derivatives share weights and are evaluated on the current state of
both clouds at every ODE evaluation, so the clouds interact at every step (the released code discards the cross
output). Without the ODE (``transformer_ode=False``) the same function is applied as ``transformer_layers``
residual layers with their own weights, the GeoTransformer-like variant.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .graph import check_shape
from .ode import ODESettings, State, integrate


class FPAttention(nn.Module):
    """Multi-head attention with an additive position term: (Nq, d) queries over (Nk, d) keys -> (Nq, d)."""

    def __init__(self, dim: int, hidden: int, heads: int):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.q, self.k, self.v = (nn.Linear(dim, hidden, bias=False) for _ in range(3))
        self.pos_q, self.pos_k = (nn.Linear(dim, hidden, bias=False) for _ in range(2))
        self.out = nn.Linear(hidden, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        return x.view(x.shape[0], self.heads, self.dh).transpose(0, 1)  # (heads, N, dh)

    def forward(self, query: torch.Tensor, key: torch.Tensor, pos_query: torch.Tensor,
                pos_key: torch.Tensor) -> torch.Tensor:
        """softmax(q k^T / sqrt(dh) + p_q p_k^T / sqrt(dh)) v, per head, concatenated and projected.

        Args:
            query: (Nq, d) query features; ``pos_query`` (Nq, d) the query side of the position term.
            key: (Nk, d) key (and value) features; ``pos_key`` (Nk, d) the key side of the position term.
        """
        check_shape("pos_query", pos_query, query.shape[0], query.shape[1])
        check_shape("pos_key", pos_key, key.shape[0], query.shape[1])
        # d^s = d^e = dh, so the two scaled products are one product of concatenated heads
        q = torch.cat([self._split(self.q(query)), self._split(self.pos_q(pos_query))], dim=-1)
        k = torch.cat([self._split(self.k(key)), self._split(self.pos_k(pos_key))], dim=-1)
        attn = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(self.dh), dim=-1)  # (heads, Nq, Nk)
        out = (attn @ self._split(self.v(key))).transpose(0, 1).reshape(query.shape[0], -1)
        return self.out(out)


def ffn(dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, dim))


class FPTransformerFunc(nn.Module):
    """The ODE function of the pair state (F^U, E^U, F^V, E^V), each (N_U or N_V, d).

    ``update_positions=False`` drops f_fc (dE/dt = 0): the last discrete layer's position update would be read
    by nothing.
    """

    def __init__(self, dim: int, hidden: int, heads: int, ffn_hidden: int, update_positions: bool = True):
        super().__init__()
        self.norm_f, self.norm_e = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.self_attn = FPAttention(dim, hidden, heads)
        self.ate_norm1, self.ate_norm2, self.ate_ffn = nn.LayerNorm(dim), nn.LayerNorm(dim), ffn(dim, ffn_hidden)
        self.cross_query_norm = nn.LayerNorm(dim)
        self.cross_attn = FPAttention(dim, hidden, heads)
        self.sc_norm, self.sc_ffn = nn.LayerNorm(dim), ffn(dim, ffn_hidden)
        self.fc = nn.Sequential(nn.LayerNorm(dim), ffn(dim, ffn_hidden)) if update_positions else None
        self.evaluations = 0

    def _self(self, f: torch.Tensor, e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """f_s_att, f_s_ate and the normalised E of one cloud."""
        fn, en = self.norm_f(f), self.norm_e(e)
        s_att = self.self_attn(fn, fn, pos_query=fn, pos_key=en)
        x = self.ate_norm1(f + s_att)
        return s_att, self.ate_norm2(x + self.ate_ffn(x)), en

    def _sc(self, s_att: torch.Tensor, other_ate: torch.Tensor, en: torch.Tensor,
            other_en: torch.Tensor) -> torch.Tensor:
        """f_sc = combine(f_s_att, f_c_att) of one cloud given the other's output block."""
        c_att = self.cross_attn(self.cross_query_norm(s_att), other_ate, pos_query=en, pos_key=other_en)
        y = s_att + c_att
        return y + self.sc_ffn(self.sc_norm(y))

    def forward(self, t: torch.Tensor | None, state: State) -> State:
        fu, eu, fv, ev = state
        u_att, u_ate, u_en = self._self(fu, eu)
        v_att, v_ate, v_en = self._self(fv, ev)
        self.evaluations += 1
        deu, dev = (self.fc(eu), self.fc(ev)) if self.fc is not None else (torch.zeros_like(eu), torch.zeros_like(ev))
        return self._sc(u_att, v_ate, u_en, v_en), deu, self._sc(v_att, u_ate, v_en, u_en), dev


class FeaturePositionTransformer(nn.Module):
    """[F^U, E^U], [F^V, E^V] -> their embeddings at time T (or after the discrete layers)."""

    def __init__(self, dim: int, config):
        super().__init__()
        self.ode = config.transformer_ode
        self.t_end, self.settings = config.transformer_time, ODESettings.from_config(config)
        count = 1 if self.ode else config.transformer_layers
        self.funcs = nn.ModuleList([
            FPTransformerFunc(dim, config.transformer_hidden, config.heads, config.ffn_hidden,
                              update_positions=self.ode or layer < count - 1)
            for layer in range(count)
        ])

    def forward(self, fu: torch.Tensor, eu: torch.Tensor, fv: torch.Tensor, ev: torch.Tensor) -> State:
        """Args: F^U, E^U (N_U, d) and F^V, E^V (N_V, d). Returns the four embeddings, same shapes."""
        check_shape("eu", eu, fu.shape[0], fu.shape[1])
        check_shape("ev", ev, fv.shape[0], fu.shape[1])
        state = (fu, eu, fv, ev)
        if self.ode:
            return integrate(self.funcs[0], state, self.t_end, self.settings)
        for func in self.funcs:
            state = tuple(s + ds for s, ds in zip(state, func(None, state)))
        return state
