"""Synthetic rigid motion as ground truth (the paper's synthetic SE(3) tables)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import se3
from ..core import Cloud, Pair
from ..errors import ConfigError
from .base import Perturbation, _copy_meta

MODES = ("same-scan", "compose")


MAX_SHIFT_M = 1e4  # a larger shift leaves float32 coordinates with no centimetres


@dataclass(frozen=True)
class SE3Params:
    """Per-axis uniform ranges: translation in metres (x, y, z in [-max, max]); rotation in degrees
    (roll, pitch, yaw in [0, max], as the paper states them).

    mode: ``same-scan`` makes the source a moved copy of the target scan: every point of the scan goes to the
    source (with probability ``keep``), to the target (``keep``) or to neither, so the two sides share no point and
    no point corresponds exactly; ``compose`` moves the real source and composes the motion into its ground truth.
    keep: the fraction of the scan each side gets in ``same-scan``, in (0, 0.5] (0.5 splits it in two halves).
    """

    x_m: float = 1.0
    y_m: float = 2.0
    z_m: float = 0.5
    roll_deg: float = 2.0
    pitch_deg: float = 2.0
    yaw_deg: float = 15.0
    mode: str = "same-scan"
    keep: float = 0.5

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"se3: mode={self.mode!r}, expected one of {', '.join(MODES)}")
        for key, high in (("x_m", MAX_SHIFT_M), ("y_m", MAX_SHIFT_M), ("z_m", MAX_SHIFT_M), ("roll_deg", 180.0),
                          ("pitch_deg", 180.0), ("yaw_deg", 180.0)):
            if not 0 <= getattr(self, key) <= high:
                raise ConfigError(f"se3: {key} is a range half-width in [0, {high:g}], got {getattr(self, key)}")
        if not 0 < self.keep <= 0.5:
            raise ConfigError(f"se3: keep is the fraction of the scan each side gets, in (0, 0.5] so that source "
                              f"and target share no point, got {self.keep}")


class SyntheticSE3(Perturbation):
    """A random rigid transform becomes (part of) the ground truth."""

    name = "se3"
    description = "Synthetic SE(3) ground truth (paper ranges: x+-1, y+-2, z+-0.5 m; roll/pitch 0-2, yaw 0-15 deg)"
    Config = SE3Params

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        p = self.params
        t = rng.uniform(-1, 1, 3) * [p.x_m, p.y_m, p.z_m]
        roll, pitch, yaw = np.radians(rng.uniform(0, 1, 3) * [p.roll_deg, p.pitch_deg, p.yaw_deg])
        return se3.make_T(se3.euler_zyx_to_R(yaw, pitch, roll), t)

    def apply(self, pair: Pair, rng: np.random.Generator) -> Pair:
        M = self.draw(rng)
        draws: dict[str, int] = {}
        if self.params.mode == "same-scan":
            source, target = _split(pair.target, self.params.keep, rng)
            draws = {"source_points": len(source), "target_points": len(target)}
            # target = M @ source, so the source is the scan moved by inv(M).
            out = replace(pair, source=source.with_points(se3.apply(se3.inv(M), source.points)), target=target,
                          T_gt=M, T_init=np.eye(4), gt_provenance="synthetic", meta=_copy_meta(pair.meta))
        else:
            # source' = inv(M) source, so target ~ T_gt source = T_gt M source'.
            source = pair.source.with_points(se3.apply(se3.inv(M), pair.source.points))
            # An initial guess for the old source is one for the moved source once composed the same way.
            out = replace(pair, source=source, T_gt=pair.T_gt @ M, T_init=pair.T_init @ M,
                          gt_provenance=f"{pair.gt_provenance}+synthetic",
                          meta=_copy_meta(pair.meta))
        self.record(out, T=se3.to_3x4_row(M), **draws)
        return out


def _split(cloud: Cloud, fraction: float, rng: np.random.Generator) -> tuple[Cloud, Cloud]:
    """Two disjoint random subsets of ``cloud``, each holding about ``fraction`` of it, in the original order."""
    u = rng.random(len(cloud))
    return cloud.select(u < fraction), cloud.select(u >= 1.0 - fraction)
