"""Additive noise on point coordinates."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Cloud
from ..errors import ConfigError
from .base import PointwisePerturbation, check_side

MAX_SIGMA_M = 1e3  # metres: far beyond any scene (the paper's figure goes to 1.5 m); float32 stays finite


@dataclass(frozen=True)
class GaussianParams:
    """sigma: standard deviation per coordinate, metres (0.25 m is the paper's KITTI noise table);
    clip: if > 0, each noise component is clipped to +-clip metres; on: source, target or both."""

    sigma: float = 0.25
    clip: float = 0.0
    on: str = "both"

    def __post_init__(self) -> None:
        if not 0 <= self.sigma <= MAX_SIGMA_M:
            raise ConfigError(f"gaussian: sigma must be in [0, {MAX_SIGMA_M:g}] metres, got {self.sigma}")
        if not 0 <= self.clip <= MAX_SIGMA_M:
            raise ConfigError(f"gaussian: clip must be in [0, {MAX_SIGMA_M:g}] metres (0 = no clipping), "
                              f"got {self.clip}")
        check_side(self.on)


class Gaussian(PointwisePerturbation):
    """Additive white Gaussian noise N(0, sigma^2) on every coordinate."""

    name = "gaussian"
    description = "Additive white Gaussian noise on point coordinates (sigma in m; the paper uses 0.25 and 1.5)"
    Config = GaussianParams

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        noise = rng.normal(0.0, self.params.sigma, size=cloud.points.shape)
        if self.params.clip > 0:
            noise = np.clip(noise, -self.params.clip, self.params.clip)
        draws = {"measured_sigma": float(noise.std()) if noise.size else 0.0}
        return cloud.with_points(cloud.points + noise.astype(np.float32)), draws
