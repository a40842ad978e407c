"""The neural-ODE wrapper: integrate a (tuple) state from 0 to T with torchdiffeq and keep the end state.

Both ODEs of PosDiffNet (the Beltrami diffusion over [0, 1], the transformer over [0, 2]) go through here, with
the solver settings of the configuration: the paper's dopri5 with rtol = atol = 0.01, or the released code's
fixed-step Euler (step 1), where the tolerances have no effect.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from .config import ADAPTIVE_SOLVERS

State = tuple[torch.Tensor, ...]


@dataclass(frozen=True)
class ODESettings:
    """Solver settings: a torchdiffeq ``method``, the step of fixed-grid solvers, the tolerances and step cap of
    adaptive ones."""

    method: str = "dopri5"
    step: float = 1.0
    rtol: float = 0.01
    atol: float = 0.01
    max_steps: int = 64

    @classmethod
    def from_config(cls, config) -> ODESettings:
        return cls(config.ode_method, config.ode_step, config.ode_rtol, config.ode_atol, config.ode_max_steps)


def integrate(func: Callable[[torch.Tensor, State], State], state: State, t_end: float,
              settings: ODESettings) -> State:
    """Solve ``dz/dt = func(t, z)`` from ``z(0) = state`` to ``t_end``.

    Args:
        func: the dynamics; takes the time (a scalar tensor) and the state tuple, returns a tuple of the same
            shapes.
        state: tensors of any shapes (the state may be split, e.g. features and positions of two clouds).
        t_end: the terminal time T > 0.
        settings: the solver.

    Returns:
        z(T), a tuple shaped like ``state``. Gradients flow through the solver's steps (no adjoint: the ODEs
        are shallow, and backpropagating through the steps is exact).

    Raises:
        RuntimeError: an adaptive solver needed more than ``settings.max_steps`` steps.
    """
    from torchdiffeq import odeint

    t = torch.tensor([0.0, t_end], dtype=state[0].dtype, device=state[0].device)
    if settings.method in ADAPTIVE_SOLVERS:
        kwargs = {"rtol": settings.rtol, "atol": settings.atol, "options": {"max_num_steps": settings.max_steps}}
    else:
        kwargs = {"options": {"step_size": settings.step}}
    try:
        solution = odeint(func, tuple(state), t, method=settings.method, **kwargs)
    except AssertionError as exc:  # torchdiffeq's way of saying it ran out of steps
        if "max_num_steps" in str(exc):
            raise RuntimeError(f"the {settings.method} ODE solver gave up after {settings.max_steps} steps "
                               f"(raise ode_max_steps or the tolerances, or use a fixed-step solver)") from None
        raise
    return tuple(s[-1] for s in solution)
