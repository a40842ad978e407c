"""The LiDAR equation, one return per beam: what the weather does to a scan whose sensor sits at the origin.

Each point of a scan is a beam that came back. A Lambertian target of reflectivity ``rho`` at range ``R`` returns
the power ``P = rho / R^2`` in clear air (LISA's normalised units, system constant 1), and the weather multiplies it
by the two-way Beer-Lambert transmittance ``exp(-2 alpha R)``. A return is reported when its power exceeds
``P_min = 0.9 / R_max^2``, a 90 %-reflective target at the sensor's maximum range. Particles in the beam (rain,
snow) or the fog itself send echoes of their own, and the sensor reports the strongest one (LISA's "strongest" mode).

References:
    V. Kilic et al., "Lidar Light Scattering Augmentation (LISA): Physics-based Simulation of Adverse Weather
    Conditions for 3D Object Detection", arXiv:2107.07004, 2021.
    M. Hahner et al., "Fog Simulation on Real LiDAR Point Clouds for 3D Object Detection in Adverse Weather",
    ICCV 2021.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

STEP_M = 0.05  # range grid of the echo profiles: finer than any sensor's range resolution
# Intensities are not calibrated to the threshold: a return whose modelled clear-air power is below it (a dark or
# zero-intensity point) was still detected, so it is given this margin (3 dB) over the threshold.
UNMODELLED_MARGIN = 2.0


@dataclass(frozen=True)
class Sensor:
    """The optics the weather acts through.

    Attributes:
        max_range_m: clear-air range of a 90 %-reflective target; sets the detection threshold.
        min_range_m: no echo is received from closer than this (bistatic blind zone).
        divergence_rad: full beam divergence; the beam's diameter at range R is ``divergence_rad * R``.
        range_accuracy_m: range noise at the detection threshold (it shrinks as 1 / sqrt(2 SNR)).
    """

    max_range_m: float
    min_range_m: float
    divergence_rad: float
    range_accuracy_m: float

    @property
    def p_min(self) -> float:
        return 0.9 / self.max_range_m**2


@dataclass(frozen=True)
class Echoes:
    """The strongest spurious echo of each beam: range (m) and power (normalised units, 0 where there is none)."""

    range_m: np.ndarray
    power: np.ndarray


@dataclass(frozen=True)
class Result:
    """A scan after the weather: ``keep`` (N,) marks the beams still reported; ``points`` and ``reflectivity``
    (apparent, after attenuation) are those of the kept beams, in their original order."""

    points: np.ndarray
    keep: np.ndarray
    reflectivity: np.ndarray
    draws: dict[str, Any]


def apply(points: np.ndarray, ranges: np.ndarray, rho: np.ndarray, alpha: float, echoes: Echoes, sensor: Sensor,
          rng: np.random.Generator) -> Result:
    """Attenuate every return, drop those below the threshold, and let stronger spurious echoes replace them.

    Args:
        points: (N, 3) returns, sensor at the origin.
        ranges: (N,) their distances from the sensor, metres.
        rho: (N,) reflectivity of each return's target, in [0, 1].
        alpha: extinction coefficient, 1/m.
        echoes: the strongest spurious echo of each beam (:func:`particle_echoes` or :func:`fog_echoes`).
        sensor: detection threshold and range noise.
        rng: the pair's random stream.
    """
    safe = np.maximum(ranges, 1e-6)
    p_clear = rho / safe**2
    p_clear = np.where(p_clear < sensor.p_min, UNMODELLED_MARGIN * sensor.p_min, p_clear)
    transmittance = np.exp(-2.0 * alpha * ranges)
    p_hard = p_clear * transmittance
    spurious = (echoes.power >= sensor.p_min) & (echoes.power > p_hard)
    lost = ~spurious & (p_hard < sensor.p_min)
    keep = ~lost
    # The clean scan already carries the noise of its own SNR: add only the variance the weaker echo brings.
    extra_var = 0.5 * sensor.range_accuracy_m**2 * np.maximum(sensor.p_min / p_hard - sensor.p_min / p_clear, 0.0)
    new_range = np.where(spurious, echoes.range_m, ranges + np.sqrt(extra_var) * rng.standard_normal(len(ranges)))
    new_rho = np.where(spurious, echoes.power * echoes.range_m**2, rho * transmittance)
    scale = (new_range / safe)[keep]
    kept_real = keep & ~spurious
    draws = {
        "beams": int(len(points)),
        "lost": int(lost.sum()),
        "spurious": int(spurious.sum()),
        "kept": int(kept_real.sum()),
        "mean_transmittance": float(transmittance[kept_real].mean()) if kept_real.any() else 0.0,
        "spurious_median_range_m": float(np.median(echoes.range_m[spurious])) if spurious.any() else 0.0,
    }
    return Result((points[keep] * scale[:, None]).astype(np.float32), keep, new_rho[keep], draws)


@dataclass(frozen=True)
class ExponentialSizes:
    """A particle size distribution ``N(D) = n0 exp(-lam D)``: n0 in m^-3 mm^-1, lam in 1/mm, D in mm."""

    n0: float
    lam: float

    def extinction_per_m(self) -> float:
        """Geometric-optics extinction (efficiency 2, particles much larger than 905 nm), as LISA's Mie
        integral gives for rain and snow: ``alpha = (pi / 4) * 2 * int D^2 N(D) dD = pi n0 / lam^3``."""
        return math.pi * self.n0 / self.lam**3 * 1e-6


def particle_echoes(ranges: np.ndarray, alpha: float, sizes: ExponentialSizes, reflectivity: float, sensor: Sensor,
                    rng: np.random.Generator) -> Echoes:
    """LISA's hybrid Monte Carlo, drawing only the particles that the sensor can detect.

    A particle of diameter D at range r fills the fraction ``min((D / (divergence r))^2, 1)`` of the beam and
    returns ``reflectivity * fraction * exp(-2 alpha r) / r^2``; it is detectable above a diameter ``D_min(r)``.
    Detectable particles along a beam form a Poisson process whose rate is the beam's cross-section times the
    number density above ``D_min(r)``; given that, D is ``D_min + Exponential(1 / lam)`` (the exponential size
    distribution is memoryless), so a 120k-beam scan needs only a few thousand draws.
    """
    n = len(ranges)
    if n == 0 or sizes.n0 <= 0:
        return Echoes(np.zeros(n), np.zeros(n))
    grid = np.arange(sensor.min_range_m, max(float(ranges.max()), sensor.min_range_m) + 2 * STEP_M, STEP_M)
    beam_mm = 1e3 * sensor.divergence_rad * grid
    d_min_mm = beam_mm * grid * np.sqrt(sensor.p_min * np.exp(2.0 * alpha * grid) / reflectivity)
    area_m2 = math.pi / 4.0 * (beam_mm * 1e-3) ** 2
    rate = np.where(d_min_mm < beam_mm, area_m2 * sizes.n0 / sizes.lam * np.exp(-sizes.lam * d_min_mm), 0.0)
    expected = _cumulative(rate)
    mu = np.interp(ranges, grid, expected, left=0.0)
    beam = np.repeat(np.arange(n), rng.poisson(mu))
    r = np.interp(rng.random(len(beam)) * mu[beam], expected, grid)
    d_mm = np.interp(r, grid, d_min_mm) + rng.exponential(1.0 / sizes.lam, len(beam))
    fill = np.minimum((d_mm / (1e3 * sensor.divergence_rad * r)) ** 2, 1.0)
    power = reflectivity * fill * np.exp(-2.0 * alpha * r) / r**2
    return _strongest(n, beam, r, power)


def fog_echoes(ranges: np.ndarray, alpha: float, beta: float, pulse_m: float, sensor: Sensor,
               rng: np.random.Generator) -> Echoes:
    """The fog as a soft target (Hahner et al. 2021, Eq. 9): its echo at apparent range R is
    ``pi beta int h(R - R') exp(-2 alpha R') / R'^2 dR'`` over the lit fog, with the sin^2 pulse ``h`` of length
    ``pulse_m = c tau_H``, in the units where a hard target returns ``rho / R^2``.

    The echo has no sharp peak, so where it beats the target the reported range is drawn from the echo's power
    profile between the blind zone and the target (Hahner et al. add range noise to the fog points likewise).
    """
    n = len(ranges)
    if n == 0 or beta <= 0:
        return Echoes(np.zeros(n), np.zeros(n))
    grid = np.arange(0.0, float(ranges.max()) + pulse_m + 2 * STEP_M, STEP_M)
    lit = np.where(grid >= sensor.min_range_m, np.exp(-2.0 * alpha * grid) / np.maximum(grid, STEP_M) ** 2, 0.0)
    pulse = np.sin(np.pi * np.arange(0.0, pulse_m, STEP_M) / pulse_m) ** 2
    echo = math.pi * beta * np.convolve(lit, pulse)[: len(grid)] * STEP_M
    # The causal convolution delays the echo by half a pulse; shifting it back puts a hard target's peak at R.
    apparent = np.maximum(grid - pulse_m / 2.0, sensor.min_range_m)
    before = np.clip(np.searchsorted(apparent, ranges, side="right") - 1, 0, len(grid) - 1)
    power = np.maximum.accumulate(echo)[before]
    profile = _cumulative(echo)
    r = np.interp(rng.random(n) * profile[before], profile, apparent)
    return Echoes(np.where(power > 0, r, 0.0), power)


def _cumulative(rate: np.ndarray) -> np.ndarray:
    """Trapezoid running integral on the STEP_M grid, made strictly increasing so that np.interp can invert it."""
    out = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * STEP_M)])
    return out + np.arange(len(out)) * 1e-15


def _strongest(n: int, beam: np.ndarray, r: np.ndarray, power: np.ndarray) -> Echoes:
    range_m, best = np.zeros(n), np.zeros(n)
    if len(beam):
        order = np.lexsort((power, beam))
        last = order[np.r_[np.flatnonzero(np.diff(beam[order])), len(order) - 1]]
        range_m[beam[last]], best[beam[last]] = r[last], power[last]
    return Echoes(range_m, best)
