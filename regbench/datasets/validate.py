"""Data checked at the door: a pose is a rigid transform, a point file holds what its header declares. Every
failure is a :class:`~regbench.errors.DataError` naming the file (and the line, where there is one), raised when
the data is loaded, so that nothing downstream (a method, a report, a resume) ever sees it.

- Poses and calibrations: finite, the rotation orthonormal to :data:`RIGID_TOL` with determinant +1, the bottom
  row (0, 0, 0, 1). KITTI's published poses are within 3e-7 of that; a non-rigid line is damage, not rounding.
- PLY files: the header must parse, and the body must hold every point it declares (Open3D reads a truncated or
  short file without an error, filling the missing points with whatever memory held).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import se3
from ..errors import DataError

RIGID_TOL = 1e-6
_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
              "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def check_pose(T: np.ndarray, where: str, what: str = "pose", tol: float = RIGID_TOL) -> np.ndarray:
    """``T`` when it is a finite rigid 4x4 transform; else a DataError at ``where`` (``path:line``)."""
    T = np.asarray(T, dtype=np.float64)
    if not np.isfinite(T).all():
        raise DataError(f"{where}: the {what} has NaN or infinite values")
    error = se3.rigidity_error(T)
    if error > tol:
        det = float(np.linalg.det(T[:3, :3]))
        raise DataError(f"{where}: the {what} is not rigid (rotation orthonormality / determinant "
                        f"error {error:.1e} > {tol:.0e}, det {det:.6g})")
    return T


def check_ply(path: Path) -> int:
    """The number of points the PLY file ``path`` declares, once its body is checked to hold them all."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
            size = path.stat().st_size
    except OSError as exc:
        raise DataError(f"cannot read point file {path}: {exc.strerror or exc}") from None
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise DataError(f"corrupt point cloud {path}: not a PLY file (no 'ply' ... 'end_header' header)")
    body = head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head)
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt, elements = "", []  # (name, count, row bytes or None for lists)
    for number, line in enumerate(lines, 1):
        words = line.split()
        try:
            if words[:1] == ["format"]:
                fmt = words[1]
            elif words[:1] == ["element"]:
                elements.append([words[1], int(words[2]), 0])
            elif words[:1] == ["property"] and elements:
                if words[1] == "list":
                    elements[-1][2] = None
                elif elements[-1][2] is not None:
                    elements[-1][2] += _PLY_SIZES[words[1]]
        except (IndexError, KeyError, ValueError):
            raise DataError(f"corrupt point cloud {path}:{number}: bad PLY header line {line!r}") from None
    vertices = next((e for e in elements if e[0] == "vertex"), None)
    if vertices is None or vertices[1] < 0:
        raise DataError(f"corrupt point cloud {path}: its PLY header declares no vertex element")
    if fmt.startswith("binary"):
        fixed = 0
        for _, count, row in elements:
            if row is None:  # a list property (faces): the size varies; the vertices come first, check those
                break
            fixed += count * row
        if size - body < fixed:
            raise DataError(f"corrupt point cloud {path}: truncated ({size - body} bytes after the header, the "
                            f"{vertices[1]} points it declares need {fixed})")
    elif fmt == "ascii":
        with open(path, "rb") as f:
            f.seek(body)
            rows = sum(1 for line in f if line.strip())
        if rows < sum(count for _, count, _ in elements):
            raise DataError(f"corrupt point cloud {path}: {rows} data lines, its header declares "
                            f"{sum(count for _, count, _ in elements)}")
    else:
        raise DataError(f"corrupt point cloud {path}: unknown PLY format {fmt!r}")
    return vertices[1]
