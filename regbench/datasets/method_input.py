"""The input setting of a split: how many points of each scan every method is given (``[input]`` in a split file).

The released PosDiffNet code gives every network 1024 points per cloud, and the paper's baseline rows come from
that setting; regbench's default is the full scan. ``[input] points = 1024`` (the ``*-paper`` splits) gives every
method of the split the same N points per cloud, drawn from the pair's own random stream, so all methods of a run
see identical clouds and the result does not depend on the worker count.

Where it sits in a pair's life: after the scans are read and prepared (``[scans]``) and after the perturbations
that form the pair (``se3`` in ``same-scan`` mode makes the source from the target scan, so each side is sampled
once it exists); before every perturbation that corrupts points (``gaussian``, ``dropout``, weather, ...). The
released loader (``getPointCloud_boreas`` / ``getPointCloud`` in the PosDiffNet code) truncates the pre-sampled
scan to N points, pads it and permutes it; its noise helper (``jitter_pointcloud``, DCP's) acts on those N-point
arrays, and its one folder of pre-sampled scans serves the clean and the noisy tables alike, so noise is drawn on
the sampled points, never before sampling. See docs/datasets.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core import Cloud, Pair
from ..errors import ConfigError

#: The released PosDiffNet setting (``_C.num_points = 1024`` in its config).
PAPER_POINTS = 1024
SAMPLING = ("random", "first")


@dataclass(frozen=True)
class InputParams:
    """points: points per cloud given to every method (0 = the full scan; 1024 = the paper's setting);
    sampling: ``random`` (a uniform random subset without replacement, drawn per cloud from the pair's stream:
    the stand-in for the released code's unreleased pre-sampling) or ``first`` (the first N points in the
    file's order: the released rule itself, right for scans stored pre-sampled); pad: a cloud with fewer points
    is padded to N by repeating its point number n // 6, as the released loader does (false: keep it short)."""

    points: int = 0
    sampling: str = "random"
    pad: bool = True

    def __post_init__(self) -> None:
        if self.points < 0:
            raise ConfigError(f"input: points must be >= 0 (0 = the full scan), got {self.points}")
        if self.sampling not in SAMPLING:
            raise ConfigError(f"input: sampling={self.sampling!r}, expected one of {', '.join(SAMPLING)}")

    @property
    def active(self) -> bool:
        return self.points > 0


def sample_cloud(cloud: Cloud, p: InputParams, rng: np.random.Generator) -> Cloud:
    """``p.points`` points of ``cloud`` by ``p.sampling``; fewer are padded (``p.pad``) by repeating one point."""
    n = len(cloud)
    if n > p.points:
        index = np.arange(p.points) if p.sampling == "first" else np.sort(rng.choice(n, p.points, replace=False))
    elif n < p.points and p.pad and n:
        index = np.r_[np.arange(n), np.full(p.points - n, n // 6)]
    else:
        return cloud
    return cloud.select(index)


def apply(pair: Pair, p: InputParams, rng: np.random.Generator) -> Pair:
    """The pair as the methods get it: each cloud sampled by ``p`` (target first, then source)."""
    if not p.active:
        return pair
    counts = (len(pair.source), len(pair.target))
    target = sample_cloud(pair.target, p, rng)
    source = sample_cloud(pair.source, p, rng)
    meta = {k: list(v) if isinstance(v, list) else v for k, v in pair.meta.items()}
    out = replace(pair, source=source, target=target, meta=meta)
    out.record("input", {"points": p.points, "sampling": p.sampling, "pad": p.pad,
                         "source_points_in": counts[0], "target_points_in": counts[1]})
    return out


def position(perturbations: list) -> int:
    """How many of a split's perturbations run before the input sampling: the leading ones that form the pair
    (not point-wise, i.e. ``se3``), so that a synthetic pair's two sides are each sampled."""
    from ..perturbations.base import PointwisePerturbation

    k = 0
    while k < len(perturbations) and not isinstance(perturbations[k], PointwisePerturbation):
        k += 1
    return k
