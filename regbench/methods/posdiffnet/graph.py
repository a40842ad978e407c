"""kNN graphs in torch, shape checks and the padding row of KPConv-style neighbour tables."""

from __future__ import annotations

import torch

# Rows of the distance matrix computed at once: bounds the memory of a kNN search to CHUNK x N floats.
CHUNK = 2048


def check_shape(name: str, tensor: torch.Tensor, *dims: int | None) -> None:
    """Raise ValueError unless ``tensor`` has ``len(dims)`` dimensions matching ``dims`` (None: any size)."""
    if tensor.dim() != len(dims) or any(d is not None and s != d for s, d in zip(tensor.shape, dims)):
        want = "(" + ", ".join("*" if d is None else str(d) for d in dims) + ")"
        raise ValueError(f"{name} has shape {tuple(tensor.shape)}, expected {want}")


def knn_graph(positions: torch.Tensor, k: int) -> torch.Tensor:
    """The ``k`` nearest nodes of every node (itself included, first) in the L2 metric of ``positions``.

    Args:
        positions: (N, C) node coordinates (any width: 3-D points or a learnt positional half).
        k: neighbours per node; clipped to N.

    Returns:
        (N, min(k, N)) int64 neighbour indices, nearest first. Not differentiable (indices), by design: the
        graph is rewired, the features flowing along it carry the gradient.
    """
    check_shape("positions", positions, None, None)
    k = min(k, positions.shape[0])
    with torch.no_grad():
        rows = []
        for start in range(0, positions.shape[0], CHUNK):
            d = torch.cdist(positions[start:start + CHUNK], positions)
            rows.append(d.topk(k, dim=1, largest=False).indices)
        return torch.cat(rows, dim=0)


def pad_row(features: torch.Tensor, value: float = 0.0) -> torch.Tensor:
    """Append one row of ``value``: the "shadow" entry that padded neighbour indices point to. (N+1, C)."""
    return torch.cat([features, features.new_full((1, features.shape[1]), value)], dim=0)
