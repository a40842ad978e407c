"""What keeps a run folder the evidence of one run: one owner at a time, the data it was computed from, and no
temporaries left behind by an owner that was killed.

- **Owner lock.** ``run_dir/.lock`` is held with ``flock`` by the one process writing the folder. The kernel drops
  the lock when that process dies, however it dies (``kill -9`` included), so a lock can never go stale; a
  second process is refused with the owner's PID.
- **Data fingerprint.** Every stored pair records a hash of what it was computed from (frames, ground truth, and
  the scan files it read: paths, sizes, modification times), so a resume over other data is refused.
- **Temporaries.** Files a killed owner was writing (``pairs.csv.tmpPID``...) are removed by the next owner.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any

from .errors import DataWarning, RegbenchError

LOCK_NAME = ".lock"
# what a writer of this folder leaves while it writes: removed by the next owner (the writer is dead by then)
TEMPORARY_GLOBS = ("pairs.csv.tmp*", "summary.json.tmp*", "results.sqlite.tmp*")


class OwnerLock:
    """Exclusive ownership of a run folder, for as long as this object is open (or this process lives)."""

    def __init__(self, run_dir: Path | str):
        self.run_dir = Path(run_dir)
        self._fd: int | None = None
        path = self.run_dir / LOCK_NAME
        while self._fd is None:
            try:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                raise RegbenchError(f"cannot use {self.run_dir} as a run folder: {exc.strerror or exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise RegbenchError(f"{self.run_dir} is in use by another regbench process (PID {owner}); wait for "
                                    f"it to finish (or stop it), or choose another --out") from None
            if _same_file(fd, path):
                self._fd = fd
            else:  # the previous owner removed the folder (it stored nothing) after we opened its lock: again
                os.close(fd)
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor drops the lock
            self._fd = None

    def __enter__(self) -> OwnerLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def remove_temporaries(run_dir: Path) -> list[Path]:
    """Remove what a killed owner was writing; call only while holding the :class:`OwnerLock`."""
    removed = []
    for pattern in TEMPORARY_GLOBS:
        for path in Path(run_dir).glob(pattern):
            try:
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


def pair_fingerprints(dataset, specs) -> dict[str, str]:
    """What each pair is computed from, as a short hash per pair id: its frames, ground truth and provenance, and
    the scan files it reads (path relative to the dataset root, size, modification time) where the dataset says
    where its scans are (``scan_path``)."""
    scan_path = getattr(dataset, "scan_path", None)
    root = getattr(dataset, "root", None)
    stats: dict[tuple[str, int], Any] = {}

    def scan_facts(seq: str, frame: int) -> Any:
        if scan_path is None:
            return None
        if (seq, frame) not in stats:
            path = Path(scan_path(seq, frame))
            try:
                st = path.stat()
                facts: Any = [st.st_size, st.st_mtime_ns]
            except OSError:
                facts = None
            name = str(path.relative_to(root)) if root is not None and path.is_relative_to(root) else str(path)
            stats[(seq, frame)] = [name, facts]
        return stats[(seq, frame)]

    out = {}
    for spec in specs:
        facts = [spec.pair_id, spec.seq, spec.target_frame, spec.source_frame,
                 [float(v) for v in spec.T_gt.ravel()], spec.gt_provenance,
                 scan_facts(spec.seq, spec.target_frame), scan_facts(spec.seq, spec.source_frame)]
        out[spec.pair_id] = hashlib.sha256(json.dumps(facts).encode()).hexdigest()[:16]
    return out


def check_same_data(run_dir: Path, stored: dict[str, str | None], current: dict[str, str]) -> None:
    """Refuse to resume over other data. ``stored``: pair id -> the fingerprint its row was computed from (None in
    folders written before fingerprints existed: those pairs are resumed unchecked, with a warning)."""
    if not stored:
        return
    unknown = [p for p, h in stored.items() if h is None]
    if unknown:
        warnings.warn(f"{run_dir}: {len(unknown)} stored pairs predate data fingerprints, so the data they were "
                      f"computed from cannot be checked against this run's; new pairs record it", DataWarning,
                      stacklevel=2)
    if not set(stored) & set(current):
        raise RegbenchError(f"{run_dir} holds none of this run's pairs: it was run over other data (another "
                            f"--data-root or pair list?); resume with the data it was run on, or choose another --out")
    changed = sorted(p for p, h in stored.items() if h is not None and p in current and current[p] != h)
    if changed:
        raise RegbenchError(f"{run_dir}: {len(changed)} stored pairs (e.g. {changed[0]}) were computed from other "
                            f"data (other ground truth, or scan files of another size or modification time: another "
                            f"--data-root, or rewritten scans?); resume with the data it was run on, or choose "
                            f"another --out")


def warn_changed_threads(run_dir: Path, sessions: list[dict[str, Any]], threads: int) -> None:
    before = sorted({s.get("threads") for s in sessions if s.get("threads") is not None})
    if before and before != [threads]:
        warnings.warn(f"{run_dir}: earlier pairs were computed with --threads {', '.join(map(str, before))}, these "
                      f"with --threads {threads}; methods whose results depend on their thread count may differ "
                      f"(each session's threads are recorded)", DataWarning, stacklevel=2)
