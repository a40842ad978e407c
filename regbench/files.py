"""Files the harness writes whole or not at all: a reader (a report, a resumed run, another worker) sees the old
file or the new one, never half of one, and a process killed while writing leaves only a hidden temporary
``.NAME.tmpPID`` beside the file, which the next owner of the folder removes (its PID names the writer)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """Where ``path`` is written before it is renamed into place."""
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: Path | str, *, fsync: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` for the block to write (by name: sqlite, torch.save, savefig...); when the
    block ends without an error, the temporary replaces ``path`` (``fsync``: its bytes reach the disk first).
    Otherwise it is removed and ``path`` is left as it was. The temporary is created anew (never through a
    symbolic link an earlier owner left there)."""
    path = Path(path)
    tmp = temporary_name(path)
    if tmp.is_symlink():
        tmp.unlink()
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    os.close(fd)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            tmp.unlink()


def atomic_write(path: Path | str, write: Callable[[Path], object], *, fsync: bool = False) -> None:
    """``write(tmp)`` into a temporary beside ``path``, then rename it into place (see :func:`atomic_path`)."""
    with atomic_path(path, fsync=fsync) as tmp:
        write(tmp)


def atomic_write_text(path: Path | str, text: str) -> None:
    """``path``'s whole new text, written atomically."""
    atomic_write(path, lambda tmp: tmp.write_text(text))
