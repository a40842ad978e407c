"""Rain, snow and fog as a beam-level LiDAR model in physical units (see :mod:`._lidar` for the mechanism).

Every beam of the scan is attenuated (Beer-Lambert), lost when its power falls below the detection threshold,
and replaced by the echo of a raindrop, a snowflake or the fog when that echo is the stronger one; reported
intensities drop with the transmittance. Works on any scan with the sensor at the origin (simulated, KITTI,
Boreas); a cloud's ``intensity`` is read as reflectivity (scaled to [0, 1] when it is 8-bit) and scaled in
place, and a cloud without one is given ``reflectivity``. Beams that returned nothing in the clean scan (sky)
are not simulated, so the clutter they would catch is missing.

References:
    V. Kilic, D. Hegde, V. Sindagi, A. B. Cooper, M. A. Foster, V. M. Patel, "Lidar Light Scattering Augmentation
    (LISA): Physics-based Simulation of Adverse Weather Conditions for 3D Object Detection", arXiv:2107.07004.
    M. Hahner, C. Sakaridis, D. Dai, L. Van Gool, "Fog Simulation on Real LiDAR Point Clouds for 3D Object
    Detection in Adverse Weather", ICCV 2021.
    M. Hahner, C. Sakaridis, M. Bijelic, F. Heide, F. Yu, D. Dai, L. Van Gool, "LiDAR Snowfall Simulation for
    Robust 3D Object Detection", CVPR 2022.
    J. S. Marshall, W. McK. Palmer, "The distribution of raindrops with size", J. Meteorology 5, 1948.
    K. L. S. Gunn, J. S. Marshall, "The distribution with size of aggregate snowflakes", J. Meteorology 15, 1958.
    H. Koschmieder, "Theorie der horizontalen Sichtweite", Beitr. Phys. freien Atm. 12, 1924.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..core import Cloud
from ..errors import ConfigError
from . import _lidar
from ._units import Length, Rate, normalise
from .base import PointwisePerturbation, check_side


@dataclass(frozen=True)
class SensorParams:
    """The LiDAR the weather acts on; the defaults are LISA's optics on an HDL-64E-class sensor (KITTI).

    max_range_m: clear-air range of a 90 %-reflective target, metres (sets the threshold 0.9 / max_range_m^2);
    min_range_m: blind zone of the bistatic optics, metres (no echo from closer; LISA: 1.5 m);
    divergence_mrad: full beam divergence, milliradians (LISA: 3 mrad);
    range_accuracy_m: range noise at the detection threshold, metres (LISA: 0.09 m);
    reflectivity: target reflectivity in [0, 1] assumed when a cloud has no ``intensity``;
    on: source, target or both.
    """

    what: ClassVar[str] = "weather"  # the perturbation's name, for messages

    max_range_m: Length = 120.0
    min_range_m: Length = 1.5
    divergence_mrad: float = 3.0
    range_accuracy_m: Length = 0.09
    reflectivity: float = 0.3
    on: str = "both"

    def __post_init__(self) -> None:
        name = self.what
        max_range = normalise(self, "max_range_m", "m", name)
        min_range = normalise(self, "min_range_m", "m", name)
        if not 0 <= min_range < max_range < math.inf:
            raise ConfigError(f"{name}: need 0 <= min_range_m < max_range_m (finite, metres), "
                              f"got {min_range} and {max_range}")
        if not 0 < self.divergence_mrad <= 100:
            raise ConfigError(f"{name}: divergence_mrad is the beam divergence in milliradians, in (0, 100], "
                              f"got {self.divergence_mrad}")
        if not 0 <= normalise(self, "range_accuracy_m", "m", name) < 10:
            raise ConfigError(f"{name}: range_accuracy_m must be in [0, 10) metres, got {self.range_accuracy_m}")
        if not 0 < self.reflectivity <= 1:
            raise ConfigError(f"{name}: reflectivity is a fraction in (0, 1], got {self.reflectivity}")
        check_side(self.on)

    def sensor(self) -> _lidar.Sensor:
        return _lidar.Sensor(self.max_range_m, self.min_range_m, self.divergence_mrad * 1e-3, self.range_accuracy_m)


@dataclass(frozen=True)
class PrecipitationParams(SensorParams):
    """rate: precipitation rate, mm/h; particle_reflectivity: a particle's reflectivity in (0, 1]."""

    max_rate: ClassVar[float] = 500.0
    max_rate_why: ClassVar[str] = "the heaviest rain ever measured is about 400 mm/h"

    rate: Rate = 10.0
    particle_reflectivity: float = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        rate = normalise(self, "rate", "mm/h", self.what)
        if not 0 <= rate <= self.max_rate:
            raise ConfigError(f"{self.what}: rate must be in [0, {self.max_rate:g}] mm/h ({self.max_rate_why}), "
                              f"got {rate:g}")
        if not 0 < self.particle_reflectivity <= 1:
            raise ConfigError(f"{self.what}: particle_reflectivity is a fraction in (0, 1], "
                              f"got {self.particle_reflectivity}")


@dataclass(frozen=True)
class RainParams(PrecipitationParams):
    """rate: rain rate, mm/h (2.5 moderate, 10 heavy, 50 violent); particle_reflectivity: Fresnel reflectance of
    a water drop at normal incidence (0.02, as LISA)."""

    what = "rain"


@dataclass(frozen=True)
class SnowParams(PrecipitationParams):
    """rate: snowfall rate, mm/h water equivalent (0.5 light, 1 moderate, 2.5 heavy); particle_reflectivity: a
    snowflake's reflectivity (0.9, white, as Hahner et al. 2022)."""

    what = "snow"
    max_rate = 50.0
    max_rate_why = "water equivalent: heavy snowfall is 2-5 mm/h"

    rate: Rate = 1.0
    particle_reflectivity: float = 0.9


@dataclass(frozen=True)
class FogParams(SensorParams):
    """visibility: meteorological visibility, metres (< 1000 fog, < 200 dense fog; ``inf`` = clear);
    contrast: the visibility's contrast threshold (0.02: Koschmieder, alpha = 3.912 / visibility; 0.05: the WMO's
    MOR used by Hahner et al.); pulse_ns: half-power pulse width, nanoseconds (Hahner et al.: 20 ns)."""

    visibility: Length = 100.0
    contrast: float = 0.02
    pulse_ns: float = 20.0

    what = "fog"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not normalise(self, "visibility", "m", "fog") > 0:
            raise ConfigError(f"fog: visibility must be > 0 metres, got {self.visibility}")
        if not 0 < self.contrast < 1:
            raise ConfigError(f"fog: contrast is a threshold in (0, 1), got {self.contrast}")
        if not 0 < self.pulse_ns <= 1000:
            raise ConfigError(f"fog: pulse_ns is the pulse width in nanoseconds, in (0, 1000], got {self.pulse_ns}")


class _Weather(PointwisePerturbation):
    """The shared beam model; subclasses give the extinction coefficient and the spurious echoes."""

    def extinction_per_m(self) -> float:
        raise NotImplementedError

    def echoes(self, ranges: np.ndarray, alpha: float, rng: np.random.Generator) -> _lidar.Echoes:
        raise NotImplementedError

    def perturb_cloud(self, cloud: Cloud, rng: np.random.Generator) -> tuple[Cloud, dict[str, Any]]:
        alpha = self.extinction_per_m()
        rho, full_scale = _reflectivity(cloud, self.params.reflectivity)
        ranges = np.linalg.norm(cloud.points.astype(np.float64), axis=1)
        echoes = self.echoes(ranges, alpha, rng)
        result = _lidar.apply(cloud.points, ranges, rho, alpha, echoes, self.params.sensor(), rng)
        out = cloud.select(result.keep).with_points(result.points)
        if full_scale is not None:
            out.attrs["intensity"] = (result.reflectivity * full_scale).astype(cloud.attrs["intensity"].dtype)
        return out, {"alpha_per_m": alpha, **result.draws}


class _Particles(_Weather):
    """Rain and snow: discrete particles of an exponential size distribution, extinction from the same sizes."""

    def sizes(self) -> _lidar.ExponentialSizes:
        raise NotImplementedError

    def extinction_per_m(self) -> float:
        return self.sizes().extinction_per_m() if self.params.rate > 0 else 0.0

    def echoes(self, ranges: np.ndarray, alpha: float, rng: np.random.Generator) -> _lidar.Echoes:
        if self.params.rate <= 0:
            return _lidar.Echoes(np.zeros(len(ranges)), np.zeros(len(ranges)))
        return _lidar.particle_echoes(ranges, alpha, self.sizes(), self.params.particle_reflectivity,
                                      self.params.sensor(), rng)


class Rain(_Particles):
    """Rain (LISA): Marshall-Palmer drops, N(D) = 8000 exp(-4.1 R^-0.21 D) m^-3 mm^-1 for a rain rate R in mm/h,
    so alpha = 3.65e-4 R^0.63 1/m (1.6e-3 at 10 mm/h); drops near the sensor return spurious points."""

    name = "rain"
    description = "Rain at rate mm/h (LISA, Marshall-Palmer drops): extinction, lost returns, drop echoes"
    Config = RainParams

    def sizes(self) -> _lidar.ExponentialSizes:
        return _lidar.ExponentialSizes(8000.0, 4.1 * self.params.rate**-0.21)


class Snow(_Particles):
    """Snowfall (LISA; Hahner et al. 2022): Gunn-Marshall flakes, N(D) = 7600 R^-0.87 exp(-2.55 R^-0.48 D)
    m^-3 mm^-1 for a water-equivalent rate R in mm/h, so alpha = 1.44e-3 R^0.57 1/m; white flakes near the
    sensor return many spurious points."""

    name = "snow"
    description = "Snowfall at rate mm/h water equivalent (Gunn-Marshall flakes): extinction, lost returns, echoes"
    Config = SnowParams

    def sizes(self) -> _lidar.ExponentialSizes:
        rate = self.params.rate
        return _lidar.ExponentialSizes(7600.0 * rate**-0.87, 2.55 * rate**-0.48)


class Fog(_Weather):
    """Fog (Hahner et al. 2021): extinction alpha = -ln(contrast) / visibility (Koschmieder), backscatter
    beta = 0.046 / MOR with MOR = ln(20) / alpha, and the fog's own echo near the sensor as a soft target."""

    name = "fog"
    description = "Fog at visibility m (Koschmieder extinction, Hahner et al. soft-target echo): lost returns, echoes"
    Config = FogParams

    def extinction_per_m(self) -> float:
        return -math.log(self.params.contrast) / self.params.visibility

    def echoes(self, ranges: np.ndarray, alpha: float, rng: np.random.Generator) -> _lidar.Echoes:
        beta = 0.046 * alpha / math.log(20.0)
        pulse_m = 299_792_458.0 * self.params.pulse_ns * 1e-9
        return _lidar.fog_echoes(ranges, alpha, beta, pulse_m, self.params.sensor(), rng)


def _reflectivity(cloud: Cloud, default: float) -> tuple[np.ndarray, float | None]:
    """Each point's reflectivity in [0, 1] and the intensity's full scale (None when the cloud has none)."""
    intensity = cloud.attrs.get("intensity")
    if intensity is None or len(intensity) == 0:
        return np.full(len(cloud), default), None
    values = np.asarray(intensity, dtype=np.float64)
    top = float(values.max())
    # KITTI and the simulator store [0, 1]; many drivers store 8-bit counts.
    full_scale = 1.0 if top <= 1.0 else 255.0 if top <= 255.0 else top
    return np.clip(values / full_scale, 0.0, 1.0), full_scale
