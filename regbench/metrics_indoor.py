"""Registration recall of the indoor benchmarks (3DMatch / 3DLoMatch), from the pairs' covariances.

The Redwood / 3DMatch criterion (Choi et al. 2015; the 3DMatch toolbox's ``mrEvaluateRegistration``): with
``E = inv(T_gt) @ T_est`` and ``xi = (t, q_xyz)`` of E (the unit quaternion taken with w >= 0), the pair is
registered when ``xi^T Sigma xi / Sigma[0, 0] < threshold^2`` (threshold 0.2 m; the toolbox writes <=, which
differs only on a set of measure zero), Sigma being the pair's matrix from gt.info. Only pairs with j - i > 1
count (the benchmark never scores consecutive fragments); a scene's recall is its registered pairs over its
counted pairs, and the benchmark's RR is the mean over scenes.
(The Python port in Predator's scripts also drops a scene's first gt.log pair, whose index 0 doubles as "no
pair" in its mask; the toolbox does not, and neither does this.)
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from . import se3


def covariance_error(T_est: np.ndarray, T_gt: np.ndarray, sigma: np.ndarray) -> float:
    """``xi^T Sigma xi / Sigma[0, 0]`` for the error ``inv(T_gt) @ T_est`` (m^2)."""
    from scipy.spatial.transform import Rotation

    E = se3.inv(np.asarray(T_gt, dtype=np.float64)) @ np.asarray(T_est, dtype=np.float64)
    q = Rotation.from_matrix(E[:3, :3]).as_quat()  # x, y, z, w
    if q[3] < 0:
        q = -q
    xi = np.concatenate([E[:3, 3], q[:3]])
    sigma = np.asarray(sigma, dtype=np.float64)
    return float(xi @ sigma @ xi / sigma[0, 0])


def summarize_stored(pair_ids: list[str], errors: np.ndarray, failed: np.ndarray,
                     threshold_m: float = 0.2) -> dict | None:
    """The indoor recall of a run from its stored per-pair errors (``indoor_err_m2``, NaN where none), or None
    when no pair has one (an outdoor run).

    Pair ids are ``scene/TARGET-SOURCE``. A failed pair whose error could not be computed (its worker died)
    counts as a miss; an ok pair without one (no gt.info entry) is not counted; pairs with source - target <= 1
    are not counted, as in :func:`registration_recall`.
    """
    errors = np.asarray(errors, dtype=np.float64)
    if not np.isfinite(errors).any():
        return None
    counted: dict[str, int] = defaultdict(int)
    good: dict[str, int] = defaultdict(int)
    for pair_id, err, fail in zip(pair_ids, errors, failed):
        scene, _, frames = pair_id.rpartition("/")
        target, _, source = frames.partition("-")
        if int(source) - int(target) <= 1 or (not np.isfinite(err) and not fail):
            continue
        counted[scene] += 1
        good[scene] += bool(np.isfinite(err) and err < threshold_m ** 2)
    scenes = {s: good[s] / counted[s] for s in sorted(counted)}
    return {"rr": float(np.mean(list(scenes.values()))) if scenes else float("nan"), "scenes": scenes,
            "pairs": int(sum(counted.values())), "registered": int(sum(good.values())), "threshold_m": threshold_m}


@dataclass(frozen=True)
class IndoorPair:
    """One evaluated pair: scene, fragment numbers (target i, source j), both transforms and gt.info's Sigma."""

    scene: str
    target: int
    source: int
    T_est: np.ndarray
    T_gt: np.ndarray
    sigma: np.ndarray


def registration_recall(pairs: Iterable[IndoorPair], threshold_m: float = 0.2) -> dict:
    """``{"rr": mean over scenes, "scenes": {scene: recall}, "pairs": counted, "registered": n}``.

    Pairs with ``source - target <= 1`` are not counted. A pair the method failed on should be passed with its
    fallback estimate (the harness scores failures at their initial guess), so that it counts as a miss.
    """
    counted: dict[str, int] = defaultdict(int)
    good: dict[str, int] = defaultdict(int)
    for p in pairs:
        if p.source - p.target <= 1:
            continue
        counted[p.scene] += 1
        good[p.scene] += covariance_error(p.T_est, p.T_gt, p.sigma) < threshold_m ** 2
    scenes = {s: good[s] / counted[s] for s in sorted(counted)}
    return {"rr": float(np.mean(list(scenes.values()))) if scenes else float("nan"), "scenes": scenes,
            "pairs": int(sum(counted.values())), "registered": int(sum(good.values()))}
