"""Metrics against independent computations (quaternions, explicit Euler formulas), wrap-around included."""

from __future__ import annotations

import numpy as np
import pytest

from regbench import se3
from regbench.metrics import pose_error as metrics


def _random_T(rng, max_angle=np.pi):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues
    return se3.make_T(R, rng.normal(scale=3, size=3)), axis, angle


def test_rre_equals_angle_of_relative_rotation():
    rng = np.random.default_rng(0)
    for _ in range(200):
        T_gt, _, _ = _random_T(rng)
        D, _, angle = _random_T(rng)
        T_est = se3.make_T(D[:3, :3] @ T_gt[:3, :3], T_gt[:3, 3])
        assert metrics.rre_deg(T_est[:3, :3], T_gt[:3, :3]) == pytest.approx(np.degrees(angle), abs=1e-6)


def test_rte_is_translation_distance():
    rng = np.random.default_rng(1)
    T_est, T_gt = _random_T(rng)[0], _random_T(rng)[0]
    err = metrics.pair_errors(T_est, T_gt)
    assert err["rte_m"] == pytest.approx(np.sqrt(((T_est[:3, 3] - T_gt[:3, 3]) ** 2).sum()))


def _extrinsic_zyx_angles(R):
    """Independent decomposition of R = Rx(c) Ry(b) Rz(a) -> (a, b, c) degrees (scipy's lowercase 'zyx')."""
    b = np.arcsin(np.clip(R[0, 2], -1, 1))
    a = np.arctan2(-R[0, 1], R[0, 0])
    c = np.arctan2(-R[1, 2], R[2, 2])
    return np.degrees([a, b, c])


def test_euler_matches_explicit_decomposition():
    rng = np.random.default_rng(2)
    for _ in range(100):
        a, b, c = rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4), rng.uniform(-np.pi, np.pi)
        R = se3.rot_x(c) @ se3.rot_y(b) @ se3.rot_z(a)
        np.testing.assert_allclose(metrics.euler_deg(R), _extrinsic_zyx_angles(R), atol=1e-6)
        np.testing.assert_allclose(_extrinsic_zyx_angles(R), np.degrees([a, b, c]), atol=1e-6)


def test_euler_equals_scipys_zyx_on_random_and_gimbal_locked_rotations():
    from scipy.spatial.transform import Rotation

    rotations = Rotation.random(500, random_state=7)
    R = rotations.as_matrix()
    np.testing.assert_allclose(metrics.euler_deg(R), rotations.as_euler("zyx", degrees=True), atol=1e-9)
    np.testing.assert_allclose(metrics.euler_deg(R.reshape(50, 10, 3, 3)).reshape(500, 3),
                               rotations.as_euler("zyx", degrees=True), atol=1e-9)  # batched over leading axes
    for b in (90.0, -90.0):  # scipy sets the third angle to 0 at gimbal lock (and warns)
        locked = Rotation.from_euler("zyx", [30.0, b, 50.0], degrees=True)
        with pytest.warns(UserWarning, match="Gimbal"):
            expected = locked.as_euler("zyx", degrees=True)
        assert abs(expected[2]) < 1e-9
        np.testing.assert_allclose(metrics.euler_deg(locked.as_matrix()), expected, atol=1e-6)


def test_euler_differences_wrap_near_180():
    # gt yaw 179 deg, estimate -179 deg: the error is 2 deg, not 358.
    R_gt = se3.rot_z(np.radians(179.0))
    R_est = se3.rot_z(np.radians(-179.0))
    err = metrics.pair_errors(se3.make_T(R_est), se3.make_T(R_gt))
    assert err["dr_0_deg"] == pytest.approx(2.0, abs=1e-9)
    assert err["rre_deg"] == pytest.approx(2.0, abs=1e-9)
    assert metrics.wrap_deg(180.0) == 180.0 and metrics.wrap_deg(-180.0) == 180.0
    np.testing.assert_allclose(metrics.wrap_deg(np.array([190.0, -190.0, 540.0])), [-170.0, 170.0, 180.0])


def test_summary_pools_pairs_and_axes():
    rng = np.random.default_rng(3)
    n = 50
    T_gt = np.stack([_random_T(rng, 0.3)[0] for _ in range(n)])
    T_est = T_gt.copy()
    T_est[:, :3, 3] += rng.normal(scale=0.5, size=(n, 3))
    yaw_err = rng.normal(scale=3.0, size=n)
    for k in range(n):
        T_est[k, :3, :3] = se3.rot_x(np.radians(yaw_err[k])) @ T_gt[k, :3, :3]
    errors = metrics.pair_errors(T_est, T_gt)
    ok = np.ones(n, bool)
    ok[0] = False
    s = metrics.summarize(errors, ok, np.full(n, 0.1), np.full(n, 5.0))
    dt = (T_est[:, :3, 3] - T_gt[:, :3, 3]).reshape(-1)
    assert s["paper"]["rte_mae_m"] == pytest.approx(np.abs(dt).mean())
    assert s["paper"]["rte_rmse_m"] == pytest.approx(np.sqrt((dt**2).mean()))
    # independent Euler differences, wrapped
    ang = lambda T: np.array([_extrinsic_zyx_angles(R) for R in T[:, :3, :3]])  # noqa: E731
    dr = (ang(T_est) - ang(T_gt) + 180) % 360 - 180
    assert s["paper"]["rre_mae_deg"] == pytest.approx(np.abs(dr).mean(), rel=1e-6)
    assert s["paper"]["rre_rmse_deg"] == pytest.approx(np.sqrt((dr**2).mean()), rel=1e-6)
    rte = np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    assert s["isotropic"]["rte_median_m"] == pytest.approx(np.median(rte))
    success = ok & (np.abs(yaw_err) < 5) & (rte < 2)
    assert s["recall"]["rr"] == pytest.approx(success.mean())
    assert s["recall"]["te_m"] == pytest.approx(rte[success].mean())
    assert s["failed"] == 1 and s["pairs"] == n


def test_mac_thresholds_are_stricter():
    err = {"rre_deg": np.array([1.0, 1.0]), "rte_m": np.array([0.5, 1.0])}
    err.update({f"dr_{k}_deg": np.zeros(2) for k in range(3)})
    err.update({f"dt_{a}_m": np.zeros(2) for a in "xyz"})
    ok = np.ones(2, bool)
    assert metrics.summarize(err, ok)["recall"]["rr"] == 1.0
    assert metrics.summarize(err, ok, thresholds=metrics.THRESHOLD_PRESETS["mac"])["recall"]["rr"] == 0.5
