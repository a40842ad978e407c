"""Private folders of sequences being simulated, and the clean-up of those whose writer was killed.

Many processes (several runs, several users of one cache) may simulate into one cache at once, so a clean-up
must never remove a folder a live process is still writing. Each writer holds an ``flock`` on a file inside its
folder for as long as it writes (the kernel drops it when the writer dies, however it dies); a folder whose lock
can be taken is abandoned. A folder without that file (just made, or being published, or from an older regbench)
is judged by the PID in its name: kept while that process lives.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

WRITER_LOCK = ".writer.lock"
PREFIXES = (".tmp-", ".stale-")  # .tmp-SEQ-PID-HEX (being written), .stale-SEQ-PID-HEX (being deleted)


@contextlib.contextmanager
def writing(folder: Path) -> Iterator[Path]:
    """Make ``folder`` and hold its writer lock while the block runs."""
    folder.mkdir(parents=True)
    fd = os.open(folder / WRITER_LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield folder
    finally:
        os.close(fd)


def before_publish(folder: Path) -> None:
    """Drop the lock file from a finished folder before it is renamed into place (the lock itself is still held
    until :func:`writing` ends; meanwhile the PID in the folder's name protects it)."""
    (folder / WRITER_LOCK).unlink(missing_ok=True)


def remove_abandoned(parent: Path) -> list[Path]:
    """Remove the private folders under ``parent`` whose writer is dead; returns what was removed."""
    removed = []
    if not parent.is_dir():
        return removed
    for path in sorted(parent.iterdir()):
        if path.name.startswith(PREFIXES) and path.is_dir():
            with _claim(path) as claimed:
                if claimed:
                    shutil.rmtree(path, ignore_errors=True)
                    removed.append(path)
    return removed


def remove_abandoned_files(parent: Path, marker: str = ".tmp") -> list[Path]:
    """Remove ``.NAME.tmpPID`` files under ``parent`` whose writing process is dead."""
    removed = []
    if not parent.is_dir():
        return removed
    for path in parent.glob(f".*{marker}*"):
        pid = path.name.rpartition(marker)[2]
        if path.is_file() and pid.isdigit() and not _alive(int(pid)):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


@contextlib.contextmanager
def _claim(folder: Path) -> Iterator[bool]:
    """True (while the block runs) when ``folder`` is abandoned and now ours to remove."""
    try:
        fd = os.open(folder / WRITER_LOCK, os.O_RDWR | os.O_CLOEXEC)
    except FileNotFoundError:
        yield not _alive(_pid_of(folder))
        return
    except OSError:
        yield False
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False  # its writer is alive and writing
            return
        yield True
    finally:
        os.close(fd)


def _pid_of(folder: Path) -> int | None:
    parts = folder.name.split("-")  # .tmp-SEQ-PID-HEX; SEQ has no dash
    return int(parts[2]) if len(parts) >= 4 and parts[2].isdigit() else None


def _alive(pid: int | None) -> bool:
    if pid is None:
        return True  # a name we did not make: leave it alone
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True
