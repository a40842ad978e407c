"""An example regbench plugin: a centroid-alignment baseline in a dozen lines.

    regbench run --plugin examples/my_baseline.py --method centroid --split sim --limit 10
    regbench list methods --plugin examples/my_baseline.py
"""

from dataclasses import dataclass

import numpy as np

from regbench.plugin import Estimate, Method


@dataclass(frozen=True)
class CentroidConfig:
    max_range_m: float = 60.0  # ignore far points, whose density differs most between scans


class Centroid(Method):
    name = "centroid"
    description = "Aligns the centroids of the two clouds (translation only); an example plugin"
    Config = CentroidConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        def centre(points: np.ndarray) -> np.ndarray:
            near = points[np.linalg.norm(points, axis=1) < self.config.max_range_m]
            return (near if len(near) else points).mean(axis=0)

        T = np.eye(4)
        T[:3, 3] = centre(target) - centre(source)
        return Estimate(T, {"points": len(source)})
