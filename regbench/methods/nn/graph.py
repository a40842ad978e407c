"""kNN graphs in torch, shape checks and the padding row of KPConv-style neighbour tables."""

from __future__ import annotations

import math

import torch

# Rows of the distance matrix computed at once: bounds the memory of a kNN search to CHUNK x N floats.
CHUNK = 2048
# From this many nodes a kNN whose positions span three dimensions goes to a KD-tree (below it the dense search is
# as fast).
KDTREE_MIN_NODES = 256


def check_shape(name: str, tensor: torch.Tensor, *dims: int | None) -> None:
    """Raise ValueError unless ``tensor`` has ``len(dims)`` dimensions matching ``dims`` (None: any size)."""
    if tensor.dim() != len(dims) or any(d is not None and s != d for s, d in zip(tensor.shape, dims)):
        want = "(" + ", ".join("*" if d is None else str(d) for d in dims) + ")"
        raise ValueError(f"{name} has shape {tuple(tensor.shape)}, expected {want}")


def knn_graph(positions: torch.Tensor, k: int, include_self: bool = True,
              rows: torch.Tensor | None = None) -> torch.Tensor:
    """The ``k`` nearest nodes of every node in the L2 metric of ``positions``.

    Args:
        positions: (N, C) node coordinates (any width: 3-D points or a learnt positional half).
        k: neighbours per node; clipped to N (to N - 1 without the node itself).
        include_self: the node itself is one of its k (first); off: k *other* nodes (the released code's
            top-(k + 1) without the first).
        rows: (M,) indices of the nodes whose neighbours are wanted (default: all); row i of the result is
            row ``rows[i]`` of the whole graph.

    Returns:
        (N or M, k') int64 neighbour indices, nearest first. Not differentiable (indices), by design: the
        graph is rewired, the features flowing along it carry the gradient.
    """
    check_shape("positions", positions, None, None)
    n = positions.shape[0]
    skip = 0 if include_self or n == 1 else 1
    k = min(k + skip, n)
    queries = torch.arange(n, device=positions.device) if rows is None else rows
    if len(queries) == 0:
        return queries.new_zeros((0, k - skip))
    if positions.device.type == "cpu" and n >= KDTREE_MIN_NODES and _spans_three_dims(positions):
        return _kdtree_knn(positions[:, :3], k, skip, queries)
    with torch.no_grad():
        out = []
        keys = _distance_keys(positions)
        for start in range(0, len(queries), CHUNK):
            chunk = queries[start:start + CHUNK]
            d = keys(start, start + len(chunk)) if rows is None else keys(chunk)
            if skip:  # the node itself is dropped by index, not by rank, so duplicate positions cannot fool it
                d[torch.arange(d.shape[0]), chunk] = float("inf")
            out.append(smallest_k(d, k)[:, :k - skip])
        return torch.cat(out, dim=0)


def _distance_keys(x: torch.Tensor):
    """``keys(a, b)``: a (b - a, N) matrix ordered as ``torch.cdist(x[a:b], x)`` (a non-decreasing map of it);
    ``keys(index)``: the same for the rows ``x[index]``.

    On the CPU with more than 25 rows or columns cdist computes ``sqrt(clamp(A B^T, 0))`` with
    ``A = [-2 x, |x|^2, 1]`` and ``B = [x, 1, |x|^2]`` (ATen's ``_euclidean_dist``); the keys are that product
    itself, computed by the same operations (bit for bit: tested), without the clamp and square root, which
    cost as much as the product and change no order (they can only merge values into ties). The k smallest
    keys are at the k smallest distances. Elsewhere the keys are cdist's distances.
    """
    n = x.shape[0]
    if x.device.type != "cpu" or n <= 25:
        return lambda a, b=None: torch.cdist(x[a:b] if b is not None else x[a], x)
    norms = x.pow(2).sum(-1, True)
    ones = torch.ones_like(norms)
    left = torch.cat([x.mul(-2), norms, ones], -1)
    right = torch.cat([x, ones, norms], -1).mT
    return lambda a, b=None: (left[a:b] if b is not None else left[a]).matmul(right)


def smallest_k(d: torch.Tensor, k: int, groups: int = 0) -> torch.Tensor:
    """``d.topk(k, dim=1, largest=False).indices`` of a contiguous (R, N) matrix, nearest first, in a few passes.

    CPU topk keeps a heap per row (about 5 ns an element: most of a dense kNN). Here the columns are dealt into
    g strided groups (column c*g + j is in group j) and only the k groups with the smallest minima are searched,
    with the columns past the last full group: every one of the row's k smallest values is in one of them (a
    value below the k-th smallest group minimum sits in a group whose minimum is below it, and a value that ties
    the k-th group minimum ties the k-th smallest value). The k groups are found the same way among the group
    minima. So the values found are exactly topk's values, nearest first; where the k-th value ties, which of
    the tied columns is taken may differ (topk's choice among ties is unspecified too). The values are read,
    never recomputed, so the result cannot depend on rounding. ``groups``: g (0: about sqrt(2 k N)).
    """
    r, n = d.shape
    g = groups or max(k, math.isqrt(2 * k * n))
    s = n // g
    if d.device.type != "cpu" or s < 4 or not d.is_contiguous():
        return d.topk(k, dim=1, largest=False).indices
    g = n // s  # the columns past g * s (fewer than s) are candidates outright
    blocks = d.as_strided((r, s, g), (n, g, 1))
    minima = blocks.amin(dim=1)  # (R, g)
    if bool(minima.isnan().any()):  # topk ranks NaN last; a group minimum would hide the group's other values
        return d.topk(k, dim=1, largest=False).indices
    chosen = smallest_k(minima, k)  # (R, k) groups
    values = blocks.gather(2, chosen[:, None].expand(r, s, k)).view(r, s * k)
    if g * s < n:
        values = torch.cat([values, d[:, g * s:]], dim=1)
    best = values.topk(k, dim=1, largest=False).indices  # position c * k + i: column c * g + chosen[i]
    block, slot = best // k, best % k
    columns = block * g + chosen.gather(1, slot.clamp(max=k - 1))
    return torch.where(best < s * k, columns, best - s * k + g * s)


def _spans_three_dims(positions: torch.Tensor) -> bool:
    """True when every column past the third is zero: then the kNN is that of the first three columns (the
    coordinate embedding [alpha x, alpha y, alpha z, 0, ...] at the start of a diffusion, or 3-D points)."""
    return positions.shape[1] <= 3 or not bool(positions[:, 3:].any())


def _kdtree_knn(xyz: torch.Tensor, k: int, skip: int, queries: torch.Tensor) -> torch.Tensor:
    """The same kNN as the dense search, by scipy's KD-tree in 3-D (O(N log N) instead of O(N^2) distances), for
    the nodes ``queries``."""
    from scipy.spatial import cKDTree

    pts = xyz.detach().to(torch.float64).numpy()
    m = len(queries)
    _, idx = cKDTree(pts).query(pts[queries.numpy()], k)
    idx = torch.from_numpy(idx.reshape(m, k)).to(torch.int64)
    if skip:  # drop the node itself by index (with duplicate points it need not come first)
        own = idx == queries[:, None]
        drop = torch.where(own.any(1), own.int().argmax(1), torch.full((m,), k - 1))
        keep = torch.ones_like(idx, dtype=torch.bool)
        keep[torch.arange(m), drop] = False
        idx = idx[keep].view(m, k - 1)
    return idx


def pad_row(features: torch.Tensor, value: float = 0.0) -> torch.Tensor:
    """Append one row of ``value``: the "shadow" entry that padded neighbour indices point to. (N+1, C)."""
    return torch.cat([features, features.new_full((1, features.shape[1]), value)], dim=0)
