"""SE(3) helpers on float64 4x4 numpy arrays (no heavy imports)."""

from __future__ import annotations

import numpy as np


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 transform from a 3x3 rotation and a 3-vector (identity where omitted)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, via the transpose of the rotation)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply T to an (N, 3) array; the result keeps the input's dtype.

    Written as three scaled columns rather than a matrix product: an (N, 3) x (3, 3) product gains nothing from
    BLAS threads, and on a busy machine those threads made it several times slower.
    """
    p = points.astype(np.float64, copy=False)
    R, t = T[:3, :3], T[:3, 3]
    out = p[:, 0:1] * R[:, 0] + p[:, 1:2] * R[:, 1] + p[:, 2:3] * R[:, 2] + t
    return out.astype(points.dtype, copy=False)


def rigidity_error(T: np.ndarray) -> float:
    """How far T is from a proper rigid transform: max of |R^T R - I|, |det R - 1| and the bottom row's error."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return float("inf")
    R = T[:3, :3]
    return float(max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0), np.abs(T[3] - [0, 0, 0, 1]).max()))


def check_rigid(T: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """Return T as a float64 4x4 array, or raise ValueError saying why it is not a rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform has shape {T.shape}, expected (4, 4)")
    if not np.all(np.isfinite(T)):
        raise ValueError("transform has non-finite entries")
    err = rigidity_error(T)
    if err > tol:
        raise ValueError(f"transform is not rigid (orthonormality / determinant error {err:.2e} > {tol:.0e})")
    return T


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler_zyx_to_R(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians (scipy's intrinsic 'ZYX' / extrinsic 'xyz')."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def to_3x4_row(T: np.ndarray) -> list[float]:
    """The 12 numbers of the top 3x4 block, row-major (KITTI's pose-file layout)."""
    return [float(v) for v in np.asarray(T)[:3, :4].reshape(-1)]


def from_3x4_row(values) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = np.asarray(values, dtype=np.float64).reshape(3, 4)
    return T
