"""Ground truth for the losses: how much each source patch (or window) overlaps each target one under T_gt.

Overlap of patches (i, j) is GeoTransformer's symmetric ratio: the share of patch i's points that have a point of
patch j within ``radius`` after moving the source by T_gt, averaged with the same share seen from patch j.
Computed on the CPU with a KD-tree and sparse products; nothing here needs gradients.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .pyramid import Pyramid

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix


def membership(groups: np.ndarray, num_points: int) -> csr_matrix:
    """Sparse (G, num_points) 0/1 matrix from a padded (G, n) table of point indices (padding = num_points)."""
    from scipy import sparse

    rows = np.repeat(np.arange(len(groups)), groups.shape[1])
    cols = groups.reshape(-1)
    keep = cols < num_points
    data = np.ones(int(keep.sum()), dtype=np.float64)
    return sparse.csr_matrix((data, (rows[keep], cols[keep])), shape=(len(groups), num_points))


def _near(queries: np.ndarray, supports: np.ndarray, radius: float, limit: int = 8) -> csr_matrix:
    """Sparse (Q, S) 0/1 matrix: support within ``radius`` of the query (among its ``limit`` nearest)."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    k = min(limit, len(supports))
    _, idx = cKDTree(supports).query(queries, k=k, distance_upper_bound=radius)
    idx = np.asarray(idx).reshape(len(queries), k)
    rows = np.repeat(np.arange(len(queries)), k)
    cols = idx.reshape(-1)
    keep = cols < len(supports)
    return sparse.csr_matrix((np.ones(int(keep.sum())), (rows[keep], cols[keep])), shape=(len(queries), len(supports)))


def group_overlap(src_points: np.ndarray, src_groups: csr_matrix, tgt_points: np.ndarray,
                  tgt_groups: csr_matrix, T_gt: np.ndarray, radius: float) -> np.ndarray:
    """Symmetric overlap ratios (Gs, Gt) of point groups (patches or windows) of two clouds.

    Args:
        src_points: (Ns, 3) source points; ``src_groups`` is their (Gs, Ns) membership.
        tgt_points: (Nt, 3) target points; ``tgt_groups`` is their (Gt, Nt) membership.
        T_gt: 4x4 transform mapping the source into the target frame.
        radius: overlap distance in metres.
    """
    moved = src_points.astype(np.float64) @ T_gt[:3, :3].T + T_gt[:3, 3]
    near = _near(moved, tgt_points.astype(np.float64), radius)  # (Ns, Nt)
    src_has = (near @ tgt_groups.T) > 0  # (Ns, Gt): source point has a near point in target group j
    tgt_has = (near.T @ src_groups.T) > 0  # (Nt, Gs)
    src_count = np.asarray((src_groups @ src_has.astype(np.float64)).todense())  # (Gs, Gt)
    tgt_count = np.asarray((tgt_groups @ tgt_has.astype(np.float64)).todense()).T  # (Gs, Gt)
    src_size = np.maximum(np.asarray(src_groups.sum(axis=1)).reshape(-1, 1), 1.0)
    tgt_size = np.maximum(np.asarray(tgt_groups.sum(axis=1)).reshape(1, -1), 1.0)
    return 0.5 * (src_count / src_size + tgt_count / tgt_size)


def _window_groups(pyramid: Pyramid, fine: int) -> csr_matrix:
    """(W, N_fine) membership: a fine point belongs to the window of its nearest patch."""
    from scipy import sparse
    from scipy.spatial import cKDTree

    points = pyramid.points[fine]
    _, nearest_patch = cKDTree(pyramid.patches).query(points, k=1)
    window = pyramid.window_of_patch[np.asarray(nearest_patch).reshape(-1)]
    return sparse.csr_matrix((np.ones(len(points)), (window, np.arange(len(points)))),
                             shape=(len(pyramid.windows), len(points)))


def pair_overlaps(src: Pyramid, tgt: Pyramid, T_gt: np.ndarray, fine: int,
                  radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth overlaps of the pair: patches (Ps, Pt) and windows (Ws, Wt), float32.

    ``fine`` is the 0-based pyramid level of the patches' points.
    """
    sp, tp = src.points[fine], tgt.points[fine]
    patches = group_overlap(sp, membership(src.patch_points, len(sp)), tp, membership(tgt.patch_points, len(tp)),
                            T_gt, radius)
    windows = group_overlap(sp, _window_groups(src, fine), tp, _window_groups(tgt, fine), T_gt, radius)
    return patches.astype(np.float32), windows.astype(np.float32)
