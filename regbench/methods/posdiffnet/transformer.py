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

from ..nn.geometric import GeometricStructureEmbedding
from ..nn.graph import check_shape
from .ode import ODESettings, State, integrate


class FPAttention(nn.Module):
    """Multi-head attention with an additive position term: (Nq, d) queries over (Nk, d) keys -> (Nq, d)."""

    def __init__(self, dim: int, hidden: int, heads: int, position_term: bool = True):
        super().__init__()
        self.heads, self.dh = heads, hidden // heads
        self.q, self.k, self.v = (nn.Linear(dim, hidden, bias=False) for _ in range(3))
        if position_term:  # without it (the geometric embedding's layout) no pos_q / pos_k weights exist
            self.pos_q, self.pos_k = (nn.Linear(dim, hidden, bias=False) for _ in range(2))
        self.out = nn.Linear(hidden, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        return x.view(x.shape[0], self.heads, self.dh).transpose(0, 1)  # (heads, N, dh)

    def forward(self, query: torch.Tensor, key: torch.Tensor, pos_query: torch.Tensor | None,
                pos_key: torch.Tensor | None, relative: torch.Tensor | None = None) -> torch.Tensor:
        """softmax(q k^T / sqrt(dh) + p_q p_k^T / sqrt(dh)) v, per head, concatenated and projected.

        Args:
            query: (Nq, d) query features; ``pos_query`` (Nq, d) the query side of the position term.
            key: (Nk, d) key (and value) features; ``pos_key`` (Nk, d) the key side of the position term.
            relative: (heads, Nq, Nk, dh) a relative position embedding (GeoTransformer's r_ij W^R) whose term
                q_i . r_ij replaces the position term; with neither (``pos_*`` None), no position term.
        """
        if relative is not None or pos_query is None:
            q, k = self._split(self.q(query)), self._split(self.k(key))
            logits = q @ k.transpose(1, 2)
            if relative is not None:
                logits = logits + (q[:, :, None] * relative).sum(-1)
            attn = torch.softmax(logits / math.sqrt(self.dh), dim=-1)
            return self.out((attn @ self._split(self.v(key))).transpose(0, 1).reshape(query.shape[0], -1))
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

    def __init__(self, dim: int, hidden: int, heads: int, ffn_hidden: int, update_positions: bool = True,
                 position_norm: bool = True, position_dynamics: str = "ffn", geometric: bool = False):
        super().__init__()
        self.norm_f = nn.LayerNorm(dim)
        self.norm_e = nn.LayerNorm(dim) if position_norm and not geometric else nn.Identity()
        self.self_attn = FPAttention(dim, hidden, heads, position_term=not geometric)
        self.ate_norm1, self.ate_norm2, self.ate_ffn = nn.LayerNorm(dim), nn.LayerNorm(dim), ffn(dim, ffn_hidden)
        self.cross_query_norm = nn.LayerNorm(dim)
        self.cross_attn = FPAttention(dim, hidden, heads, position_term=not geometric)
        self.sc_norm, self.sc_ffn = nn.LayerNorm(dim), ffn(dim, ffn_hidden)
        self.identity_dynamics = position_dynamics == "identity"
        ffn_positions = update_positions and not self.identity_dynamics and not geometric
        self.fc = nn.Sequential(nn.LayerNorm(dim), ffn(dim, ffn_hidden)) if ffn_positions else None
        self.update_positions = update_positions and not geometric
        # position_embedding=geometric: the self-attention's position term is GeoTransformer's q_i . r_ij W^R,
        # with r of each cloud set (self.relative) before an integration; the cross-attention has none
        self.relative_proj = nn.Linear(dim, hidden, bias=False) if geometric else None
        self.relative: tuple[torch.Tensor, torch.Tensor] | None = None
        self.evaluations = 0

    def set_geometry(self, ru: torch.Tensor, rv: torch.Tensor) -> None:
        """The geometric structure embeddings (N, N, d) of the two clouds, for ``position_embedding=geometric``."""
        heads, dh = self.self_attn.heads, self.self_attn.dh
        self.relative = tuple(self.relative_proj(r).view(*r.shape[:2], heads, dh).permute(2, 0, 1, 3)
                              for r in (ru, rv))

    def _self(self, f: torch.Tensor, e: torch.Tensor, relative: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """f_s_att, f_s_ate and the normalised E of one cloud."""
        fn, en = self.norm_f(f), self.norm_e(e)
        if relative is not None:
            s_att = self.self_attn(fn, fn, None, None, relative=relative)
        else:
            s_att = self.self_attn(fn, fn, pos_query=fn, pos_key=en)
        x = self.ate_norm1(f + s_att)
        return s_att, self.ate_norm2(x + self.ate_ffn(x)), en

    def _sc(self, s_att: torch.Tensor, other_ate: torch.Tensor, en: torch.Tensor,
            other_en: torch.Tensor) -> torch.Tensor:
        """f_sc = combine(f_s_att, f_c_att) of one cloud given the other's output block."""
        if self.relative_proj is not None:
            c_att = self.cross_attn(self.cross_query_norm(s_att), other_ate, None, None)
        else:
            c_att = self.cross_attn(self.cross_query_norm(s_att), other_ate, pos_query=en, pos_key=other_en)
        y = s_att + c_att
        return y + self.sc_ffn(self.sc_norm(y))

    def forward(self, t: torch.Tensor | None, state: State) -> State:
        fu, eu, fv, ev = state
        ru, rv = self.relative if self.relative is not None else (None, None)
        u_att, u_ate, u_en = self._self(fu, eu, ru)
        v_att, v_ate, v_en = self._self(fv, ev, rv)
        self.evaluations += 1
        if self.fc is not None:
            deu, dev = self.fc(eu), self.fc(ev)
        elif self.identity_dynamics and self.update_positions:  # the released ODE function: dE/dt = E
            deu, dev = eu, ev
        else:
            deu, dev = torch.zeros_like(eu), torch.zeros_like(ev)
        return self._sc(u_att, v_ate, u_en, v_en), deu, self._sc(v_att, u_ate, v_en, u_en), dev


class FeaturePositionTransformer(nn.Module):
    """[F^U, E^U], [F^V, E^V] -> their embeddings at time T (or after the discrete layers).

    With ``transformer_width`` > 0 (the released layout) F and E are first projected from ``in_dim`` to that width
    (two linear maps), the transformer runs at it, and the output features are projected to ``dim``; without it
    the transformer runs at ``in_dim`` = ``dim``.
    """

    def __init__(self, dim: int, config, in_dim: int | None = None):
        super().__init__()
        in_dim = in_dim or dim
        self.ode = config.transformer_ode
        self.t_end, self.settings = config.transformer_time, ODESettings.from_config(config)
        width = config.transformer_width or in_dim
        if not config.transformer_width and in_dim != dim:
            raise ValueError(f"the transformer's input width {in_dim} differs from d = {dim}: set transformer_width")
        projected = bool(config.transformer_width)
        self.in_proj = nn.Linear(in_dim, width) if projected else None
        self.in_proj_pos = nn.Linear(in_dim, width) if projected else None
        self.out_proj = nn.Linear(width, dim) if projected else None
        geometric = config.position_embedding == "geometric"
        self.geometry = GeometricStructureEmbedding(width) if geometric else None
        count = 1 if self.ode else config.transformer_layers
        self.funcs = nn.ModuleList([
            FPTransformerFunc(width, config.transformer_hidden, config.heads, config.ffn_hidden,
                              update_positions=self.ode or layer < count - 1, position_norm=config.position_norm,
                              position_dynamics=config.position_dynamics, geometric=geometric)
            for layer in range(count)
        ])

    def forward(self, fu: torch.Tensor, eu: torch.Tensor, fv: torch.Tensor, ev: torch.Tensor,
                pu: torch.Tensor | None = None, pv: torch.Tensor | None = None) -> State:
        """Args: F^U, E^U (N_U, d) and F^V, E^V (N_V, d); the patch centres pu, pv (N, 3) are needed only for
        the geometric embedding. Returns the four embeddings (features projected to d when projected)."""
        check_shape("eu", eu, fu.shape[0], fu.shape[1])
        check_shape("ev", ev, fv.shape[0], fu.shape[1])
        if self.in_proj is not None:
            fu, fv, eu, ev = self.in_proj(fu), self.in_proj(fv), self.in_proj_pos(eu), self.in_proj_pos(ev)
        if self.geometry is not None:
            if pu is None or pv is None:
                raise ValueError("position_embedding=geometric needs the patch centres (pu, pv)")
            ru, rv = self.geometry(pu), self.geometry(pv)
            for func in self.funcs:
                func.set_geometry(ru, rv)
        state = (fu, eu, fv, ev)
        if self.ode:
            state = integrate(self.funcs[0], state, self.t_end, self.settings)
        else:
            for func in self.funcs:
                state = tuple(s + ds for s, ds in zip(state, func(None, state)))
        if self.out_proj is not None:
            fu, eu, fv, ev = state
            state = (self.out_proj(fu), eu, self.out_proj(fv), ev)
        return state
