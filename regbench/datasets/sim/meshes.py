"""Triangle meshes as numpy arrays: unit templates, vectorised instancing and per-material grouping.

The scene is made of thousands of small objects; building each as an Open3D mesh would cost more than the
whole ray casting, so objects are stamped out of templates in one numpy operation per kind and only the
merged per-material meshes become Open3D geometry (see :func:`to_o3d`).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]
"""(V, 3) float64 vertices and (T, 3) int64 triangle indices."""


def unit_box() -> Mesh:
    """A box with x, y in [-0.5, 0.5] and z in [0, 1], so that it stands on its anchor point."""
    V = np.array([[x, y, z] for z in (0.0, 1.0) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
    T = np.array([
        [0, 2, 1], [1, 2, 3],  # bottom
        [4, 5, 6], [5, 7, 6],  # top
        [0, 1, 4], [1, 5, 4],  # y = -0.5
        [2, 6, 3], [3, 6, 7],  # y = +0.5
        [0, 4, 2], [2, 4, 6],  # x = -0.5
        [1, 3, 5], [3, 7, 5],  # x = +0.5
    ])
    return V, T


def unit_cylinder(segments: int = 8) -> Mesh:
    """An open cylinder of radius 1, z in [0, 1] (caps are never seen by a sensor below the top)."""
    a = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    V = np.concatenate([np.c_[ring, np.zeros(segments)], np.c_[ring, np.ones(segments)]])
    i = np.arange(segments)
    j = (i + 1) % segments
    T = np.concatenate([np.stack([i, j, i + segments], 1), np.stack([j, j + segments, i + segments], 1)])
    return V, T


def unit_sphere(rings: int = 4, segments: int = 8) -> Mesh:
    """A coarse UV sphere of radius 1 centred on the origin (tree crowns: blobs, not balls)."""
    polar = np.pi * np.arange(1, rings) / rings
    a = 2 * np.pi * np.arange(segments) / segments
    body = np.stack([
        np.outer(np.sin(polar), np.cos(a)).ravel(),
        np.outer(np.sin(polar), np.sin(a)).ravel(),
        np.repeat(np.cos(polar), segments),
    ], axis=1)
    V = np.concatenate([body, [[0, 0, 1], [0, 0, -1]]])
    top, bottom = len(body), len(body) + 1
    i = np.arange(segments)
    j = (i + 1) % segments
    tris = [np.stack([np.full(segments, top), i, j], 1)]
    for r in range(rings - 2):
        a0, b0 = r * segments + i, r * segments + j
        a1, b1 = a0 + segments, b0 + segments
        tris += [np.stack([a0, a1, b0], 1), np.stack([b0, a1, b1], 1)]
    last = (rings - 2) * segments
    tris.append(np.stack([np.full(segments, bottom), last + j, last + i], 1))
    return V, np.concatenate(tris)


def instances(template: Mesh, anchors: np.ndarray, scales: np.ndarray, yaws: np.ndarray) -> Mesh:
    """Stamp K copies of a template: scale per axis, rotate about z, then move to the anchor.

    Args:
        template: the unit mesh.
        anchors: (K, 3) positions of the template origin.
        scales: (K, 3) per-axis scale factors (box sizes for :func:`unit_box`).
        yaws: (K,) rotations about z in radians.

    Returns:
        One mesh of K * V vertices and K * T triangles; instance k owns triangles [k * T, (k + 1) * T).
    """
    V0, T0 = template
    anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
    local = V0[None] * np.asarray(scales, dtype=np.float64).reshape(-1, 1, 3)
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    V = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]], -1)
    V = (V + anchors[:, None]).reshape(-1, 3)
    T = (T0[None] + (np.arange(len(anchors)) * len(V0))[:, None, None]).reshape(-1, 3)
    return V, T


class MeshSet:
    """Meshes collected per material id, merged on demand into one mesh per material."""

    def __init__(self) -> None:
        self._parts: dict[int, list[Mesh]] = defaultdict(list)

    def add(self, material: int, mesh: Mesh) -> None:
        if len(mesh[1]):
            self._parts[material].append(mesh)

    def merged(self) -> dict[int, Mesh]:
        """Material id -> one mesh, in ascending material order (so geometry ids are reproducible)."""
        out = {}
        for material in sorted(self._parts):
            parts = self._parts[material]
            offsets = np.cumsum([0] + [len(V) for V, _ in parts[:-1]])
            out[material] = (np.concatenate([V for V, _ in parts]),
                             np.concatenate([T + o for (_, T), o in zip(parts, offsets)]))
        return out


def to_o3d(mesh: Mesh):
    """The mesh as an ``open3d.t.geometry.TriangleMesh`` (float32 positions, int32 indices)."""
    import open3d as o3d

    V, T = mesh
    out = o3d.t.geometry.TriangleMesh()
    out.vertex.positions = o3d.core.Tensor(np.ascontiguousarray(V, dtype=np.float32))
    out.triangle.indices = o3d.core.Tensor(np.ascontiguousarray(T, dtype=np.int32))
    return out
