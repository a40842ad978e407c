"""What a plugin author imports: the base classes of the six extension points' plugins, the types they receive and
return, and the errors to raise. Everything here is re-exported from where it lives, so ``from regbench.plugin
import ...`` stays the one import a plugin needs however the package is arranged inside.

    from regbench.plugin import Estimate, Method

    class Centroid(Method):
        name, description = "centroid", "aligns the clouds' centroids"
        def register(self, source, target):
            T = np.eye(4); T[:3, 3] = target.mean(0) - source.mean(0)
            return Estimate(T)
"""

from __future__ import annotations

from .core import Cloud, Estimate, Pair
from .datasets.base import Dataset
from .errors import ConfigError, DataError, RegbenchError, UnknownNameError
from .methods.base import Method, NoConfig
from .metrics.contract import Column, Metric, RunColumns, ScoredPair, TableSpec
from .perturbations.base import Perturbation, PointwisePerturbation

__all__ = [
    "Cloud", "Column", "ConfigError", "DataError", "Dataset", "Estimate", "Method", "Metric", "NoConfig", "Pair",
    "Perturbation", "PointwisePerturbation", "RegbenchError", "RunColumns", "ScoredPair", "TableSpec",
    "UnknownNameError",
]
