"""The data that flows through the harness: clouds, pairs and estimates.

split -> pairs -> perturbations -> method.register -> metrics -> store -> reports
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import DataError


@dataclass
class Cloud:
    """A point cloud: float32 (N, 3) points and optional per-point attributes of length N.

    Attributes are numpy arrays keyed by name, e.g. ``intensity`` (N,), ``ring`` (N,), ``time`` (N,).
    """

    points: np.ndarray
    attrs: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float32)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise DataError(f"a cloud must be (N, 3), got shape {self.points.shape}")
        for name, values in self.attrs.items():
            if len(values) != len(self.points):
                raise DataError(f"attribute {name!r} has {len(values)} values for {len(self.points)} points")

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask_or_index: np.ndarray) -> Cloud:
        """A new cloud with the chosen points, attributes kept in step."""
        return Cloud(self.points[mask_or_index], {k: v[mask_or_index] for k, v in self.attrs.items()})

    def with_points(self, points: np.ndarray) -> Cloud:
        """A new cloud with moved points and the same attributes (same N required)."""
        return Cloud(points, dict(self.attrs))

    def validate(self, what: str = "cloud") -> Cloud:
        """Raise a clear DataError for an empty cloud or non-finite coordinates."""
        if len(self.points) == 0:
            raise DataError(f"{what} is empty (0 points)")
        # One summation answers "all finite?" in a single pass (NaN and inf propagate); only a bad cloud, or one
        # whose sum overflows, pays for the per-point count.
        with np.errstate(over="ignore", invalid="ignore"):
            total = np.add.reduce(self.points, axis=None, dtype=np.float64)
        if not np.isfinite(total):
            bad = ~np.isfinite(self.points).all(axis=1)
            if bad.any():
                raise DataError(f"{what} has {int(bad.sum())} points with NaN or infinite coordinates")
        return self


@dataclass
class Pair:
    """A registration problem: find T with target ~ T @ source; ``T_gt`` is the answer.

    ``gt_provenance`` says where the ground truth came from (``official``, ``icp-refined``, ``synthetic``,
    ``simulator``). ``T_init`` is the initial guess the harness gives a method (the identity unless the split says
    otherwise); ``meta`` records what was done to the pair (perturbations and their random draws).
    """

    pair_id: str
    source: Cloud
    target: Cloud
    T_gt: np.ndarray
    gt_provenance: str = "official"
    T_init: np.ndarray = field(default_factory=lambda: np.eye(4))
    meta: dict[str, Any] = field(default_factory=dict)

    def record(self, key: str, value: Any) -> None:
        """Append a JSON-able record under ``meta[key]`` (a list), e.g. one entry per applied perturbation."""
        self.meta.setdefault(key, []).append(value)


#: ``Estimate.info["weights"]`` of a learned method that ran at its random initialisation (the run's metadata
#: counts such pairs, and reports mark its row "(untrained)").
UNTRAINED = "random (untrained)"


@dataclass
class Estimate:
    """What a method returns: ``T`` (float64 4x4) maps the source into the target frame; ``info`` holds small
    JSON-able facts (iterations, correspondences, fitness, ...)."""

    T: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
