"""The machine's resources as one line: a full disk, a file-size limit (``ulimit -f``), a read-only home or cache,
an unwritable temporary folder. Each names the path and what to do; nothing is lost (a run folder commits every
finished pair, so ``--resume`` continues it).
"""

from __future__ import annotations

import errno
import os
import signal
from pathlib import Path

_RESUME = "every finished pair is stored: rerun the command with --resume"


def ignore_file_size_signal() -> None:
    """Past ``ulimit -f`` the kernel kills a writer with SIGXFSZ; ignored, the write fails with EFBIG instead, which
    :func:`describe` turns into a line (workers inherit the disposition)."""
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def _cache_root() -> Path:
    return Path(os.environ.get("REGBENCH_CACHE") or Path.home() / ".cache" / "regbench").expanduser()


def _where(path: str) -> str:
    """What to change for a file that cannot be written at ``path``."""
    try:
        resolved = Path(path).expanduser().resolve()
        if resolved.is_relative_to(_cache_root().resolve()):
            return "point REGBENCH_CACHE at a writable folder (e.g. REGBENCH_CACHE=/tmp/regbench-cache)"
        if _is_temporary(resolved):
            return "set TMPDIR to a writable folder"
    except (OSError, RuntimeError, ValueError):
        pass
    return "choose a writable --out (or free the folder)"


def describe(exc: BaseException) -> str | None:
    """A one-line message for a resource failure, or None where ``exc`` is something else (a bug: a traceback)."""
    import sqlite3

    if isinstance(exc, sqlite3.OperationalError):
        text = str(exc)
        if "full" in text:
            return f"the results store cannot grow: {text}; free disk space, then {_RESUME}"
        if "readonly" in text or "read-only" in text or "disk I/O" in text:
            return f"the results store cannot be written: {text}; check the run folder's disk, then {_RESUME}"
        return None
    if not isinstance(exc, OSError):
        return None
    path = exc.filename if exc.filename is not None else "?"
    if isinstance(exc, FileNotFoundError) and "temporary directory" in str(exc):
        return (f"no usable temporary folder ({exc.strerror or exc}): set TMPDIR to a writable folder "
                f"(TMPDIR={os.environ.get('TMPDIR', '')!r} now)")
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"no space left writing {path} ({exc.strerror}): free disk space, then {_RESUME}"
    if exc.errno == errno.EFBIG:
        return f"file too large writing {path} (a file-size limit, ulimit -f?): raise the limit, then {_RESUME}"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR):
        return f"cannot write {path} ({exc.strerror}): {_where(str(path))}"
    return None


def _is_temporary(path: Path) -> bool:
    """Under $TMPDIR (the temporary folder Python would use where TMPDIR is unset is not named: it may hold
    anything, a run folder included)."""
    tmpdir = os.environ.get("TMPDIR")
    return bool(tmpdir) and path.is_relative_to(Path(tmpdir).expanduser().resolve())
