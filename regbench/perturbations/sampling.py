"""Fewer points: dropout (random points, whole beams, azimuth sectors), subsampling and cropping.

Each keeps the surviving points in their original order with their attributes in step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import Cloud
from ..errors import ConfigError
from . import _beams
from ._units import Angle, Length, normalise
from .base import PointwisePerturbation, check_side

DROPOUT_MODES = ("points", "beams", "sectors")


@dataclass(frozen=True)
class DropoutParams:
    """mode: ``points`` (each point independently), ``beams`` (whole lasers) or ``sectors`` (azimuth wedges);
    fraction: the share removed, of the points, of the beams (rounded to whole beams) or of the 360 degrees;
    sectors: how many equal wedges the removed azimuth is split into, at random places (mode sectors);
    beams: the sensor's number of lasers, for the ring estimate of clouds without a ``ring`` attribute
    (mode beams; 0 = as many as the elevation histogram shows); on: source, target or both."""

    mode: str = "points"
    fraction: float = 0.1
    sectors: int = 1
    beams: int = 0
    on: str = "both"

    def __post_init__(self) -> None:
        if self.mode not in DROPOUT_MODES:
            raise ConfigError(f"dropout: mode={self.mode!r}, expected one of {', '.join(DROPOUT_MODES)}")
        if not 0 <= self.fraction < 1:
            raise ConfigError(f"dropout: fraction is the share removed, in [0, 1), got {self.fraction}")
        if self.sectors < 1 or (self.sectors != 1 and self.mode != "sectors"):
            raise ConfigError(f"dropout: sectors must be >= 1 and applies to mode=sectors only, got {self.sectors}")
        if self.beams < 0 or (self.beams != 0 and self.mode != "beams"):
            raise ConfigError(f"dropout: beams must be >= 0 and applies to mode=beams only, got {self.beams}")
        check_side(self.on)


class Dropout(PointwisePerturbation):
    """Removes random points, whole beams (ring attribute, or rings estimated from elevation) or azimuth sectors."""

    name = "dropout"
    description = "Drop a fraction of the points, of the beams (ring or elevation) or of the azimuth (sectors)"
    Config = DropoutParams

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        p = self.params
        draws: dict[str, Any] = {}
        if p.mode == "points":
            keep = rng.random(len(cloud)) >= p.fraction
        elif p.mode == "beams":
            ring, count, source = _beams.rings(cloud, p.beams)
            dropped = np.sort(rng.choice(count, int(round(p.fraction * count)), replace=False)) if count else []
            keep = ~np.isin(ring, dropped)
            draws = {"rings": count, "ring_source": source, "dropped_rings": [int(r) for r in dropped]}
        else:
            width = 360.0 * p.fraction / p.sectors
            gaps = 360.0 * (1.0 - p.fraction) * rng.dirichlet(np.ones(p.sectors))
            starts = rng.uniform(0.0, 360.0) + np.concatenate([[0.0], np.cumsum(width + gaps[:-1])])
            offset = (_beams.azimuth_deg(cloud.points) - starts[0]) % 360.0
            inside = np.searchsorted(starts - starts[0], offset, side="right") - 1
            keep = offset >= (starts - starts[0])[inside] + width
            draws = {"sectors_deg": [[round(s % 360.0, 2), round((s + width) % 360.0, 2)] for s in starts]}
        return cloud.select(keep), {**draws, "removed": int((~keep).sum()), "kept": int(keep.sum())}


@dataclass(frozen=True)
class SubsampleParams:
    """points: keep this many points, drawn at random without replacement (1024 is the released PosDiffNet
    setting; a cloud with fewer keeps all; 0 = no limit); voxel_m: first keep one random point per voxel of this
    size, metres (0 = no voxel grid); on: source, target or both."""

    points: int = 1024
    voxel_m: Length = 0.0
    on: str = "both"

    def __post_init__(self) -> None:
        if self.points < 0:
            raise ConfigError(f"subsample: points must be >= 0 (0 = no limit), got {self.points}")
        if not 0 <= normalise(self, "voxel_m", "m", "subsample") < 1e3:
            raise ConfigError(f"subsample: voxel_m must be in [0, 1000) metres (0 = none), got {self.voxel_m}")
        if self.points == 0 and self.voxel_m == 0:
            raise ConfigError("subsample: nothing to do: set points > 0 or voxel_m > 0")
        check_side(self.on)


class Subsample(PointwisePerturbation):
    """A random subset of N points and/or one random point per voxel; kept points are original points."""

    name = "subsample"
    description = "Subsample to N points (1024 = released PosDiffNet setting) and/or one point per voxel (m)"
    Config = SubsampleParams

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        index = np.arange(len(cloud))
        if self.params.voxel_m > 0 and len(cloud):
            index = _one_per_voxel(cloud.points, self.params.voxel_m, rng)
        if 0 < self.params.points < len(index):
            index = np.sort(rng.choice(index, self.params.points, replace=False))
        return cloud.select(index), {"points_in": len(cloud), "points_out": int(len(index))}


def _one_per_voxel(points: np.ndarray, voxel_m: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of one randomly chosen point in every occupied voxel."""
    order = rng.permutation(len(points))
    cell = np.floor(points[order].astype(np.float64) / voxel_m).astype(np.int64)
    # lexsort is stable, so the first point of each voxel in sorted order is the first in the random order
    by_cell = np.lexsort(cell.T[::-1])
    sorted_cells = cell[by_cell]
    first = np.r_[True, (sorted_cells[1:] != sorted_cells[:-1]).any(axis=1)]
    return np.sort(order[by_cell[first]])


@dataclass(frozen=True)
class CropParams:
    """fov_deg: horizontal field of view kept, degrees in (0, 360]; heading_deg: its centre, degrees
    counter-clockwise from +x (forward); heading_jitter_deg: the centre moves by a uniform random angle within
    +-this, drawn per cloud; min_range_m / max_range_m: keep points whose distance from the sensor lies between
    them, metres (max 0 = no limit); on: source, target or both."""

    fov_deg: Angle = 180.0
    heading_deg: Angle = 0.0
    heading_jitter_deg: Angle = 0.0
    min_range_m: Length = 0.0
    max_range_m: Length = 0.0
    on: str = "both"

    def __post_init__(self) -> None:
        if not 0 < normalise(self, "fov_deg", "deg", "crop") <= 360:
            raise ConfigError(f"crop: fov_deg is the kept field of view, in (0, 360] degrees, got {self.fov_deg}")
        if not -360 <= normalise(self, "heading_deg", "deg", "crop") <= 360:
            raise ConfigError(f"crop: heading_deg must be in [-360, 360] degrees, got {self.heading_deg}")
        if not 0 <= normalise(self, "heading_jitter_deg", "deg", "crop") <= 180:
            raise ConfigError(f"crop: heading_jitter_deg must be in [0, 180] degrees, got {self.heading_jitter_deg}")
        low, high = normalise(self, "min_range_m", "m", "crop"), normalise(self, "max_range_m", "m", "crop")
        if low < 0 or high < 0 or (high > 0 and low >= high):
            raise ConfigError(f"crop: need 0 <= min_range_m < max_range_m (0 = no limit), got {low} and {high}")
        if self.fov_deg == 360 and low == 0 and high == 0:
            raise ConfigError("crop: nothing to crop: set fov_deg < 360 or a range limit")
        check_side(self.on)


class Crop(PointwisePerturbation):
    """Keeps a horizontal field of view and/or a range band around the sensor (lowers the overlap)."""

    name = "crop"
    description = "Keep a horizontal field of view (fov_deg around heading_deg) and/or a range band (m)"
    Config = CropParams

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        p = self.params
        heading = p.heading_deg + (rng.uniform(-1.0, 1.0) * p.heading_jitter_deg if p.heading_jitter_deg else 0.0)
        keep = np.ones(len(cloud), dtype=bool)
        if p.fov_deg < 360:
            off_axis = (_beams.azimuth_deg(cloud.points) - heading + 180.0) % 360.0 - 180.0
            keep &= np.abs(off_axis) <= p.fov_deg / 2
        if p.min_range_m > 0 or p.max_range_m > 0:
            ranges = np.linalg.norm(cloud.points, axis=1)
            keep &= (ranges >= p.min_range_m) & ((ranges <= p.max_range_m) if p.max_range_m > 0 else True)
        return cloud.select(keep), {"heading_deg": round(float(heading), 3), "kept": int(keep.sum()),
                                    "removed": int((~keep).sum())}
