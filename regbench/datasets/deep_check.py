"""``regbench data check --deep``: read every scan of every sequence a check found, as a run would.

The plain check looks at names, counts and sizes only; a scan full of NaN, or a folder named like a scan, passes
it. The deep check reads each scan through the dataset's own reader and the checks a run applies
(:meth:`regbench.core.Cloud.validate`), so what it passes a run can read.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from ..errors import DataError, RegbenchError
from .roots import CheckReport

MAX_LISTED = 5


def read_every_scan(cls: type, report: CheckReport, progress: Callable[[int, int], None] | None = None) -> int:
    """Add a problem to ``report`` for each sequence with unreadable scans; returns how many scans were read."""
    seqs = [row["sequence"] for row in report.rows]
    params = cls.Config()
    if seqs and "sequences" in {f.name for f in dataclasses.fields(params)}:
        params = dataclasses.replace(params, sequences=tuple(seqs))
    try:
        dataset = cls(params, data_root=report.root)
        seqs = dataset.sequences()
    except DataError:
        return 0  # the plain check has said what is wrong with the folder itself
    frames = {}
    for seq in seqs:
        try:
            frames[seq] = list(dataset.frame_ids(seq))
        except DataError:
            frames[seq] = []  # no scans at all: the plain check reports it
    total, done = sum(map(len, frames.values())), 0
    for seq, ids in frames.items():
        bad = []
        for frame in ids:
            try:
                dataset.load(seq, frame).validate(f"scan {frame}")
            except (RegbenchError, OSError, ValueError) as exc:
                bad.append(f"{frame} ({_first_line(exc)})")
            done += 1
            if progress:
                progress(done, total)
        if bad:
            listed = "; ".join(bad[:MAX_LISTED]) + (" ..." if len(bad) > MAX_LISTED else "")
            report.problems.append(f"{seq}: {len(bad)} of {len(ids)} scan(s) cannot be used: {listed}")
    return done


def _first_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text if isinstance(exc, RegbenchError) else f"{type(exc).__name__}: {text}"
