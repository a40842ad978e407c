"""An independent computation of the 3DMatch covariance recall from whole transforms (test-only: the harness
scores each pair in the worker and summarises the stored errors, regbench.metrics.indoor)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from regbench.metrics.indoor import covariance_error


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
