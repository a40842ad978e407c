"""Pair-list files: a protocol frozen as text, so it can be shared and re-run exactly.

    # regbench pair list v1
    # split: kitti-10m (version 1)            <- free-form '#' lines: where the list came from
    # columns: sequence target source T(12) provenance
    08 0 14 0.99.. -0.01.. ... 7.93.. icp-refined (cached; open3d point-to-point, ...)

One pair per line: the sequence name (no whitespace), the target and source frame numbers, the 12 numbers of the
3x4 row-major transform that maps the source scan into the target frame, then the ground truth's provenance (the
rest of the line). Numbers are written with Python's shortest round-trip repr, so reading gives back the same
float64 values.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import se3
from ..errors import DataError
from ..files import atomic_write_text

MAGIC = "# regbench pair list v1"
COLUMNS = "# columns: sequence target source T(12 numbers, 3x4 row-major, maps source into target) provenance"


@dataclass(frozen=True)
class PairEntry:
    """One pair with its ground truth: ``T`` maps scan ``source`` into the frame of scan ``target``; ``info``
    holds facts about the pair that are not written to files: ``gt`` (a refined ground truth's recipe, median
    residual, convergence), ``missing`` (why a listed pair cannot be read: it is scored as a miss)."""

    seq: str
    target: int
    source: int
    T: np.ndarray = field(compare=False)
    provenance: str = "official"
    info: dict = field(default_factory=dict, compare=False)


def write(path: Path, entries: Iterable[PairEntry], header: Iterable[str] = ()) -> int:
    """Write ``entries`` atomically (a reader never sees half a list); returns the number written."""
    path = Path(path)
    lines = [MAGIC, *(f"# {h}" for h in header), COLUMNS]
    n = 0
    for e in entries:
        if not e.seq or any(c.isspace() for c in e.seq):
            raise DataError(f"pair list: sequence name {e.seq!r} is empty or has whitespace")
        provenance = " ".join(e.provenance.split()) or "unknown"
        numbers = " ".join(repr(v) for v in se3.to_3x4_row(e.T))
        lines.append(f"{e.seq} {int(e.target)} {int(e.source)} {numbers} {provenance}")
        n += 1
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return n


def read(path: Path) -> list[PairEntry]:
    """The pairs of a pair-list file; any malformed line is a DataError naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"pair-list file not found: {path}") from None
    except UnicodeDecodeError:
        raise DataError(f"{path} is not a regbench pair list (not text)") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != MAGIC:
        raise DataError(f"{path} is not a regbench pair list (its first line must be '{MAGIC}')")
    out = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        out.append(_parse(line, f"{path}:{number}"))
    return out


def _parse(line: str, where: str) -> PairEntry:
    parts = line.split(maxsplit=15)
    if len(parts) < 16:
        raise DataError(f"{where}: expected 'sequence target source' + 12 numbers + provenance, "
                        f"got {len(parts)} fields")
    seq, target, source, *numbers, provenance = parts
    try:
        target_frame, source_frame = int(target), int(source)
        T = se3.from_3x4_row([float(v) for v in numbers])
    except ValueError as exc:
        raise DataError(f"{where}: {exc}") from None
    if se3.rigidity_error(T) > 1e-4:
        raise DataError(f"{where}: the transform is not rigid (rotation not orthonormal, or not finite)")
    return PairEntry(seq, target_frame, source_frame, T, provenance.strip())
