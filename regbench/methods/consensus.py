"""Pieces shared by the correspondence-consensus estimators (SC2-PCR, MAC): pairwise length consistency, the
weighted rigid fit and hypothesis scoring, in numpy (no torch needed), chunked so that an 8000 x 8000 problem
stays within a few hundred MB.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

ROWS_PER_CHUNK = 256


def row_chunks(n: int, rows: int = ROWS_PER_CHUNK) -> Iterator[slice]:
    for start in range(0, n, rows):
        yield slice(start, min(start + rows, n))


def pairwise_distances(points: np.ndarray, rows: slice) -> np.ndarray:
    """Euclidean distances (R, N) float32 from ``points[rows]`` to every point.

    The expansion |a|^2 + |b|^2 - 2 a.b is taken in float64, where its cancellation costs nothing that matters
    (1e-12 relative), and the result is rounded to float32 like the authors' torch code.
    """
    p = np.asarray(points, dtype=np.float64)
    sq = np.einsum("ij,ij->i", p, p)
    d2 = sq[rows, None] + sq[None, :] - 2.0 * (p[rows] @ p.T)
    return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32)


def weighted_rigid_fit(A: np.ndarray, B: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares rigid transforms B ~ R A + t (Kabsch with the reflection fix), batched.

    Args:
        A, B: (..., n, 3) matched points.
        weights: (..., n) non-negative, or None for equal weights.

    Returns:
        (..., 4, 4) float64.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    w = np.ones(A.shape[:-1]) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum(axis=-1, keepdims=True)[..., None] + 1e-6
    ca = (A * w[..., None]).sum(axis=-2, keepdims=True) / total
    cb = (B * w[..., None]).sum(axis=-2, keepdims=True) / total
    H = np.swapaxes(A - ca, -1, -2) @ ((B - cb) * w[..., None])
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[..., 2, 2] = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = cb[..., 0, :] - (R @ ca[..., 0, :, None])[..., 0]
    T = np.broadcast_to(np.eye(4), (*H.shape[:-2], 4, 4)).copy()
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    return T


def residuals(T: np.ndarray, source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """||R p + t - q|| for every transform (H, 4, 4) and every match: (H, K)."""
    moved = np.matmul(np.asarray(source, dtype=np.float64), np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]
    diff = moved - target[None]
    return np.sqrt(np.einsum("hki,hki->hk", diff, diff))


def score_hypotheses(T: np.ndarray, source: np.ndarray, target: np.ndarray, threshold: float, kind: str) -> np.ndarray:
    """Each hypothesis' score over all matches within ``threshold``: ``count`` (inliers) or ``mae`` (sum of
    (threshold - d) / threshold, MAC's "MAE" metric). (H,) float64."""
    scores = np.empty(len(T))
    for rows in row_chunks(len(T), 64):
        d = residuals(T[rows], source, target)
        inside = d < threshold
        scores[rows] = inside.sum(axis=1) if kind == "count" else ((threshold - d) / threshold * inside).sum(axis=1)
    return scores


def power_iteration(M: np.ndarray, iterations: int) -> np.ndarray:
    """Leading eigenvectors of a batch of non-negative matrices (B, n, n) by power iteration from ones, stopping
    early once an iterate repeats (numpy's allclose, as SC2-PCR's torch.allclose). Returns (B, n)."""
    v = np.ones(M.shape[:-1] + (1,), dtype=M.dtype)
    last = v
    for _ in range(iterations):
        v = M @ v
        v = v / (np.linalg.norm(v, axis=-2, keepdims=True) + 1e-6)
        if np.allclose(v, last):
            break
        last = v
    return v[..., 0]
