"""A test method with weights: it moves the source by the number in its checkpoint file (metres along x)."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


@dataclass(frozen=True)
class WeightedConfig:
    checkpoint: str = ""


class Weighted(Method):
    name = "test-weighted"
    description = "translation along x read from the checkpoint file"
    Config = WeightedConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        T = np.eye(4)
        T[0, 3] = float(Path(self.config.checkpoint).read_text()) if self.config.checkpoint else 0.0
        return Estimate(T, {})
