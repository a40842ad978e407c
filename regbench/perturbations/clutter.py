"""Outliers: points drawn uniformly in the scene's bounding box (spurious returns with no structure)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Cloud
from ..errors import ConfigError
from ._units import Length, normalise
from .base import PointwisePerturbation, check_side


@dataclass(frozen=True)
class OutliersParams:
    """fraction: outliers added per point of the cloud (0.05 adds 5 %); count: a fixed number of outliers instead
    (0 = use fraction); margin_m: the bounding box grows by this much on every side, metres; on: source, target or
    both. New points take their attributes (intensity, ring, ...) from randomly chosen points of the cloud and are
    appended after the original points, which keep their order."""

    fraction: float = 0.05
    count: int = 0
    margin_m: Length = 0.0
    on: str = "both"

    def __post_init__(self) -> None:
        if not 0 <= self.fraction <= 10:
            raise ConfigError(f"outliers: fraction is outliers per point, in [0, 10], got {self.fraction}")
        if self.count < 0:
            raise ConfigError(f"outliers: count must be >= 0 (0 = use fraction), got {self.count}")
        if self.count == 0 and self.fraction == 0:
            raise ConfigError("outliers: nothing to add: set fraction > 0 or count > 0")
        if not 0 <= normalise(self, "margin_m", "m", "outliers") < 1e4:
            raise ConfigError(f"outliers: margin_m must be in [0, 10000) metres, got {self.margin_m}")
        check_side(self.on)


class Outliers(PointwisePerturbation):
    """Uniform clutter in the axis-aligned bounding box of each cloud."""

    name = "outliers"
    description = "Uniform outliers in the scene's bounding box (fraction of the points, or count; margin in m)"
    Config = OutliersParams

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        n = len(cloud)
        added = self.params.count or int(round(self.params.fraction * n))
        if n == 0 or added == 0:
            return cloud, {"added": 0}
        low = cloud.points.min(axis=0).astype(np.float64) - self.params.margin_m
        high = cloud.points.max(axis=0).astype(np.float64) + self.params.margin_m
        clutter = rng.uniform(low, high, size=(added, 3))
        donors = rng.integers(0, n, added)
        attrs = {k: np.concatenate([v, np.asarray(v)[donors]]) for k, v in cloud.attrs.items()}
        out = Cloud(np.concatenate([cloud.points, clutter.astype(np.float32)]), attrs)
        return out, {"added": added, "box_min_m": low.round(3).tolist(), "box_max_m": high.round(3).tolist()}
