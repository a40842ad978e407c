"""The perturbation contract and the ``NAME:key=value,...`` spec syntax."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from .. import config as cfg
from ..config import ConfiguredPlugin, NoOptions
from ..core import Cloud, Pair
from ..errors import ConfigError, RegbenchError

SIDES = ("source", "target", "both")


NoParams = NoOptions  # the name a perturbation's plugin knows it by


class Perturbation(ConfiguredPlugin):
    """A seeded change to a pair. Subclasses set ``name``, ``description`` and ``Config`` (a frozen dataclass;
    units belong in the field names or docstring) and implement :meth:`apply`.

    ``apply`` must take every random draw from ``rng`` (a generator seeded by (run seed, pair id)), leave the
    input pair untouched, and call ``pair.record("perturbations", {...})`` with its parameters and draws.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    Config: ClassVar[type] = NoParams

    def __init__(self, params: Any | None = None):
        self.params = params if params is not None else self.Config()

    def apply(self, pair: Pair, rng: np.random.Generator) -> Pair:
        raise NotImplementedError

    def record(self, pair: Pair, **draws: Any) -> None:
        pair.record("perturbations", {"name": self.name, **cfg.as_dict(self.params), **draws})


class PointwisePerturbation(Perturbation):
    """A perturbation that changes clouds one at a time; ``Params.on`` picks source, target or both."""

    def apply(self, pair: Pair, rng: np.random.Generator) -> Pair:
        side = self.params.on
        draws: dict[str, Any] = {}
        source, target = pair.source, pair.target
        if side in ("source", "both"):
            source, draws["source"] = self.perturb_cloud(source, rng)
        if side in ("target", "both"):
            target, draws["target"] = self.perturb_cloud(target, rng)
        out = replace(pair, source=source, target=target, meta=_copy_meta(pair.meta))
        self.record(out, **draws)
        return out

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        raise NotImplementedError


def _copy_meta(meta: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, list) else v for k, v in meta.items()}


def check_side(on: str) -> None:
    if on not in SIDES:
        raise ConfigError(f"on={on!r}: expected one of {', '.join(SIDES)}")


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """``"gaussian:sigma=0.1,on=source"`` -> ``("gaussian", {"sigma": "0.1", "on": "source"})``."""
    name, _, rest = spec.partition(":")
    name = name.strip()
    if not name:
        raise ConfigError(f"perturbation spec {spec!r} has no name (expected NAME or NAME:key=value,...)")
    items = [item for item in rest.split(",") if item.strip()] if rest else []
    return name, cfg.parse_assignments(items, f"--perturb {name}")


def build(name: str, params: dict[str, Any] | None = None) -> Perturbation:
    """A perturbation instance from its registry name and (string or typed) parameters."""
    from ..registry import perturbations

    cls = perturbations.get(name)
    built = cfg.build(cls.Config, params or {}, what=f"{name} parameter")
    try:
        return cls(built)
    except RegbenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's bug in __init__: one line that names the perturbation
        raise RegbenchError(f"perturbation {name!r} failed to start: {type(exc).__name__}: {exc}") from None
