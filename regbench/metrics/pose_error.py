"""Per-pair errors and their aggregations, in both conventions of PROTOCOLS.md.

1. Paper convention (DCP / VCR-Net, used by every PosDiffNet "MAE / RMSE of RTE / RRE" table): R_est and R_gt
   are each converted to Euler angles (scipy's ``'zyx'``, degrees) and the three per-axis differences are
   taken; MAE and RMSE pool pairs x 3 axes. Translation likewise on the three components of t. Unlike the
   released code we wrap angle differences into (-180, 180]; reports say so.
2. Isotropic (GeoTransformer, MAC, Predator): RRE = arccos((trace(R_est^T R_gt) - 1) / 2) in degrees (computed
   as the equivalent atan2, which has no precision floor: see :func:`rre_deg`), RTE = ||t_est - t_gt|| in metres.
3. Registration recall: a pair succeeds when RRE < rot_deg and RTE < trans_m; TE / RE over successful pairs.

All test pairs count. A failed pair (the method raised, crashed, timed out or returned a non-rigid T) is
scored at its initial guess, which is what a pipeline falling back on odometry would use, and never counts as a
success in the recall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EULER_ORDER = "zyx"
PAIR_COLUMNS = ("rre_deg", "rte_m", "dr_0_deg", "dr_1_deg", "dr_2_deg", "dt_x_m", "dt_y_m", "dt_z_m")


@dataclass(frozen=True)
class Thresholds:
    """Registration-recall thresholds."""

    rot_deg: float = 5.0
    trans_m: float = 2.0
    name: str = "geotransformer"

    def label(self) -> str:
        return f"RRE < {self.rot_deg:g} deg and RTE < {self.trans_m:g} m ({self.name})"


THRESHOLD_PRESETS = {
    "geotransformer": Thresholds(5.0, 2.0, "geotransformer"),
    "mac": Thresholds(5.0, 0.6, "mac"),
}
#: The preset a report and a run's summary use unless told otherwise (GeoTransformer's KITTI thresholds, the
#: paper's); summary.json's metrics keep one section per preset, named by the preset.
DEFAULT_PRESET = "geotransformer"
DEFAULT_THRESHOLDS = THRESHOLD_PRESETS[DEFAULT_PRESET]


def wrap_deg(angle: np.ndarray) -> np.ndarray:
    """Wrap degrees into (-180, 180]."""
    out = np.mod(np.asarray(angle, dtype=np.float64) + 180.0, 360.0) - 180.0
    return np.where(out == -180.0, 180.0, out)


def euler_deg(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) Euler angles in degrees, scipy order 'zyx' (as DCP's ``npmat2euler``).

    scipy's extrinsic 'zyx' reads ``R = Rx(c) Ry(b) Rz(a)`` as (a, b, c); here in closed form, with scipy's rule at
    gimbal lock (|b| = 90 deg: c = 0). Equal to ``Rotation.from_matrix(R).as_euler('zyx', degrees=True)`` to 1e-9
    deg on rotations (tested); scipy first projects a matrix onto the rotations, so on KITTI's 10-digit poses the
    two differ by ~1e-6 deg. Not scipy itself: importing scipy.spatial costs every worker 0.4 s, a third of a run's
    fixed time, for three angles a pair."""
    assert EULER_ORDER == "zyx"
    R = np.asarray(R, dtype=np.float64)
    b = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    locked = np.abs(R[..., 0, 2]) > 1.0 - 1e-12
    a = np.where(locked, np.arctan2(R[..., 1, 0], R[..., 1, 1]), np.arctan2(-R[..., 0, 1], R[..., 0, 0]))
    c = np.where(locked, 0.0, np.arctan2(-R[..., 1, 2], R[..., 2, 2]))
    return np.degrees(np.stack([a, b, c], -1))


def rre_deg(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """Isotropic rotation error in degrees, batched over leading axes: the angle of ``R_est^T R_gt``.

    The angle is ``atan2(sin, cos)`` with ``cos = (trace - 1) / 2`` (the published formula's argument) and
    ``sin`` from the antisymmetric part, which equals ``arccos(clip(cos))`` for exact rotations but has no floor
    where a matrix is a rotation only to ~1e-7: KITTI's official relative poses are (their calibration and poses
    are printed to 10 digits), and ``arccos`` then gives 0.05 deg for a perfect estimate.
    """
    R_est, R_gt = np.asarray(R_est, dtype=np.float64), np.asarray(R_gt, dtype=np.float64)
    E = np.swapaxes(R_est, -1, -2) @ R_gt
    cos = (np.trace(E, axis1=-2, axis2=-1) - 1.0) / 2.0
    axial = np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    return np.degrees(np.arctan2(np.linalg.norm(axial, axis=-1) / 2.0, cos))


def pair_errors(T_est: np.ndarray, T_gt: np.ndarray) -> dict[str, np.ndarray]:
    """Errors of (..., 4, 4) estimates against ground truth: the columns of :data:`PAIR_COLUMNS`."""
    T_est, T_gt = np.asarray(T_est, dtype=np.float64), np.asarray(T_gt, dtype=np.float64)
    dr = wrap_deg(euler_deg(T_est[..., :3, :3]) - euler_deg(T_gt[..., :3, :3]))
    dt = T_est[..., :3, 3] - T_gt[..., :3, 3]
    out = {
        "rre_deg": rre_deg(T_est[..., :3, :3], T_gt[..., :3, :3]),
        "rte_m": np.linalg.norm(dt, axis=-1),
    }
    for k in range(3):
        out[f"dr_{k}_deg"] = dr[..., k]
    for k, axis in enumerate("xyz"):
        out[f"dt_{axis}_m"] = dt[..., k]
    return out


def _mae_rmse(values: np.ndarray) -> tuple[float, float]:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size == 0:
        return float("nan"), float("nan")
    return float(np.mean(np.abs(values))), float(np.sqrt(np.mean(values**2)))


def summarize(errors: dict[str, np.ndarray], ok: np.ndarray, times_s: np.ndarray | None = None,
              mem_mb: np.ndarray | None = None, thresholds: Thresholds = DEFAULT_THRESHOLDS) -> dict:
    """Aggregate per-pair errors (all pairs, failures included) into the numbers the reports print."""
    rre = np.asarray(errors["rre_deg"], dtype=np.float64)
    rte = np.asarray(errors["rte_m"], dtype=np.float64)
    ok = np.asarray(ok, dtype=bool)
    n = int(rre.size)
    dr = np.stack([errors[f"dr_{k}_deg"] for k in range(3)], axis=-1) if n else np.zeros((0, 3))
    dt = np.stack([errors[f"dt_{a}_m"] for a in "xyz"], axis=-1) if n else np.zeros((0, 3))
    success = ok & (rre < thresholds.rot_deg) & (rte < thresholds.trans_m)
    paper_rre_mae, paper_rre_rmse = _mae_rmse(dr)
    paper_rte_mae, paper_rte_rmse = _mae_rmse(dt)
    iso_rre_mae, iso_rre_rmse = _mae_rmse(rre)
    iso_rte_mae, iso_rte_rmse = _mae_rmse(rte)
    nan = float("nan")
    summary = {
        "pairs": n,
        "failed": int(n - ok.sum()),
        "paper": {"rte_mae_m": paper_rte_mae, "rte_rmse_m": paper_rte_rmse,
                  "rre_mae_deg": paper_rre_mae, "rre_rmse_deg": paper_rre_rmse},
        "isotropic": {"rte_mae_m": iso_rte_mae, "rte_rmse_m": iso_rte_rmse,
                      "rte_median_m": float(np.median(rte)) if n else nan,
                      "rre_mae_deg": iso_rre_mae, "rre_rmse_deg": iso_rre_rmse,
                      "rre_median_deg": float(np.median(rre)) if n else nan},
        "recall": {"thresholds": {"rot_deg": thresholds.rot_deg, "trans_m": thresholds.trans_m,
                                  "name": thresholds.name},
                   "rr": float(success.mean()) if n else nan,
                   "te_m": float(rte[success].mean()) if success.any() else nan,
                   "re_deg": float(rre[success].mean()) if success.any() else nan},
    }
    if times_s is not None:
        t = np.asarray(times_s, dtype=np.float64)[ok]
        summary["time"] = {"mean_s": float(t.mean()) if t.size else nan,
                           "median_s": float(np.median(t)) if t.size else nan}
    if mem_mb is not None:
        m = np.asarray(mem_mb, dtype=np.float64)[ok]
        summary["memory"] = {"peak_mb": float(m.max()) if m.size else nan,
                             "mean_mb": float(m.mean()) if m.size else nan}
    return summary
