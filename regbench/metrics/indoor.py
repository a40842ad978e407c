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
from typing import Any

import numpy as np

from .. import se3
from .contract import Column, Metric, RunColumns, ScoredPair, TableSpec
from .pose_error import Thresholds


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
    are not counted (the benchmark's rule).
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




class IndoorRecall(Metric):
    """The 3DMatch covariance recall, for datasets whose pairs carry a gt.info covariance (else no column value,
    no summary and no table)."""

    name = "indoor"
    description = "3DMatch / 3DLoMatch registration recall from the gt.info covariances (0.2 m), mean over scenes"
    columns = ("indoor_err_m2",)
    needs_data = True  # the pair's gt.info covariance, from the dataset
    tables = (TableSpec("indoor", "Registration recall, 3DMatch convention",
                        "A pair is registered when xi^T Sigma xi / Sigma[0,0] < 0.2^2 (Sigma from gt.info, xi = (t, "
                        "q_xyz) of inv(T_gt) T_est); pairs with j - i <= 1 are not counted; RR is averaged over "
                        "scenes. Higher is better.",
                        (Column("indoor_rr_pct", "RR (%)", "", 1, "higher"),)),)

    def score(self, pair: ScoredPair) -> dict[str, float | None]:
        if pair.dataset is None or pair.spec is None:  # a pair whose worker died: no covariance at hand
            return {}
        from ..errors import DataError

        try:
            sigma = pair.dataset.covariance(pair.spec.seq, pair.spec.target_frame, pair.spec.source_frame)
        except DataError:  # no gt.info entry for this pair: it is simply not part of the indoor recall
            return {}
        if sigma is None:  # no gt.info entry for this pair the dataset has no covariances (outdoor)
            return {}
        return {"indoor_err_m2": covariance_error(pair.T_est, pair.T_gt, sigma)}

    def summarize(self, run: RunColumns, thresholds: Thresholds) -> dict[str, Any] | None:
        return summarize_stored(run.pair_ids, run.column("indoor_err_m2"), ~run.ok)

    def report(self, run: RunColumns, thresholds: Thresholds) -> dict[str, float]:
        indoor = self.summarize(run, thresholds)
        return {"indoor_rr_pct": float("nan") if indoor is None else 100 * indoor["rr"]}
