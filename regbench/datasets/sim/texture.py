"""World-fixed surface detail, applied where a ray hits instead of being meshed: ground relief (asphalt ruts,
paving, grass tussocks) and facade relief (window reveals on a storey grid).

A flat triangle sampled by a spinning sensor shows only the sensor's own pattern (rings on the ground, columns on
walls), which sits at the same place in the sensor frame in every scan: registration then finds the identity as
good as the truth. Real surfaces carry detail fixed to the world. Meshing it would cost millions of triangles;
instead every static hit is moved along the ray as if its surface were displaced by ``delta(x, y, z)`` along its
normal, a pure function of the world point (value noise on an integer lattice, hashed), so two scans of one
place see the same relief.
"""

from __future__ import annotations

import numpy as np

from .scene import MATERIAL

GROUND_RELIEF_M = {"road": 0.025, "parking": 0.03, "sidewalk": 0.02, "curb": 0.01, "terrain": 0.07}
FACADE_MATERIALS = ("concrete", "brick", "plaster", "glass")
UNDULATION_M = 0.04
WINDOW_M = (2.7, 3.1)  # window pitch along a facade, storey height
WINDOW_RECESS_M = 0.18
MIN_COS = 0.2  # the displacement moves a hit by at most delta / MIN_COS along its ray


def _hash(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """A uniform value in [0, 1) per integer lattice point (a 32-bit integer hash, vectorised; uint32 arithmetic
    wraps modulo 2**32 by itself)."""
    with np.errstate(over="ignore"):
        h = ix.astype(np.int64).astype(np.uint32) * np.uint32(374761393) \
            + iy.astype(np.int64).astype(np.uint32) * np.uint32(668265263) + np.uint32((salt * 2147483647) & 0xFFFFFFFF)
        h = (h ^ (h >> np.uint32(13))) * np.uint32(1274126177)
    return ((h ^ (h >> np.uint32(16))) & np.uint32(0xFFFFFF)) / float(1 << 24)


def value_noise(u: np.ndarray, v: np.ndarray, scale: float, salt: int) -> np.ndarray:
    """Smooth noise in [-1, 1] with features about ``scale`` m across (bilinear with a smoothstep)."""
    u, v = u / scale, v / scale
    iu, iv = np.floor(u), np.floor(v)
    fu, fv = u - iu, v - iv
    fu, fv = fu * fu * (3 - 2 * fu), fv * fv * (3 - 2 * fv)
    a, b = _hash(iu, iv, salt), _hash(iu + 1, iv, salt)
    c, d = _hash(iu, iv + 1, salt), _hash(iu + 1, iv + 1, salt)
    return 2.0 * (a + (b - a) * fu + (c - a) * fv + (a - b - c + d) * fu * fv) - 1.0


_GROUND = np.zeros(len(MATERIAL) + 1, dtype=np.float32)
for _name, _amp in GROUND_RELIEF_M.items():
    _GROUND[MATERIAL[_name]] = _amp
_FACADE = np.zeros(len(MATERIAL) + 1, dtype=bool)
_FACADE[[MATERIAL[m] for m in FACADE_MATERIALS]] = True


def displacement(material: np.ndarray, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N,) outward displacement in metres of each hit surface at world ``points`` (N, 3) with ``normals``."""
    delta = np.zeros(len(material), dtype=np.float32)
    amp = _GROUND[material]
    g = np.flatnonzero(amp > 0)
    if len(g):
        x, y = points[g, 0], points[g, 1]
        # fine texture by material, plus the long undulation every street has (it moves the sensor's rings on
        # the ground by decimetres from one place to the next: world-fixed, so the rings stop agreeing)
        delta[g] = amp[g] * (0.6 * value_noise(x, y, 0.6, 1) + 0.4 * value_noise(x, y, 2.5, 2)) \
            + UNDULATION_M * value_noise(x, y, 8.0, 4)
    f = np.flatnonzero(_FACADE[material] & (np.abs(normals[:, 2]) < 0.5))
    if len(f):
        n = normals[f]
        # the horizontal coordinate along the wall: the same for both faces of a wall and for any wall direction
        u = points[f, 0] * np.abs(n[:, 1]) + points[f, 1] * np.abs(n[:, 0])
        z = points[f, 2]
        fu, fz = np.mod(u / WINDOW_M[0], 1.0), np.mod(z / WINDOW_M[1], 1.0)
        window = (fu > 0.22) & (fu < 0.78) & (fz > 0.3) & (fz < 0.85)
        delta[f] = -WINDOW_RECESS_M * window + 0.01 * value_noise(u, z, 0.8, 3)
    return delta


def displaced_range(t: np.ndarray, delta: np.ndarray, normals: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """The hit distance along each ray once its surface is moved by ``delta`` along its normal (first order,
    the ray's slant capped at 1 / MIN_COS)."""
    cos = np.maximum(np.abs(np.einsum("ij,ij->i", normals, dirs)), MIN_COS)
    return t - delta / cos
