"""Files the harness writes whole or not at all, and never through a link.

- Whole or not at all: a reader (a report, a resumed run, another worker) sees the old file or the new one, never
  half of one; a process killed while writing leaves only a hidden temporary ``.NAME.tmpPID`` beside the file,
  which the next owner of the folder removes (its PID names the writer). The temporary is created anew with
  ``O_CREAT | O_EXCL | O_NOFOLLOW``, and the rename replaces a link at the target's name, never its target.
- Never through a link: a symlink (or a second hard link) planted where a run folder's lock, temporary or output
  goes must never make the harness truncate or overwrite what it points to (:func:`open_lock`).
- A checkpoint's content (:func:`file_digest`) is part of a run's identity.
"""


from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from .errors import RegbenchError

_CREATE_NEW = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC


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
    _refuse_folder(path)
    os.close(_create_new(tmp))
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


def open_lock(path: Path) -> int:
    """A descriptor of the lock file ``path`` (created when missing), read-write. A symlink, a directory, a
    device or a file with other hard links at that name is refused: truncating it would write elsewhere."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, 0o644)
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # the name is a symlink
            raise RegbenchError(f"{path} is a symbolic link: regbench never writes through one; remove it") from None
        raise
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
        os.close(fd)
        what = "not a regular file" if not stat.S_ISREG(st.st_mode) else f"a file with {st.st_nlink} hard links"
        raise RegbenchError(f"{path} is {what}: regbench's lock must be its own file; remove it")
    os.set_blocking(fd, True)
    return fd


def _refuse_folder(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        raise RegbenchError(f"{path} is a folder where regbench writes a file: move it away, and run again")


def _create_new(tmp: Path) -> int:
    """A new file at ``tmp``; a leftover at that name (a dead writer's, or a planted link) is unlinked first."""
    try:
        return os.open(tmp, _CREATE_NEW, 0o644)
    except FileExistsError:
        os.unlink(tmp)  # unlinks a symlink itself, never its target
        return os.open(tmp, _CREATE_NEW, 0o644)


@contextlib.contextmanager
def atomic_open(path: Path | str, mode: str = "w", *, tmp: Path | None = None,
                newline: str | None = None) -> Iterator[IO]:
    """A file object to write ``path``'s new content into; on success it replaces ``path`` in one rename.
    ``tmp``: the temporary's name (default :func:`temporary_name`)."""
    path = Path(path)
    tmp = Path(tmp) if tmp is not None else temporary_name(path)
    _refuse_folder(path)
    fd = _create_new(tmp)
    try:
        kwargs = {} if "b" in mode else {"encoding": "utf-8", "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


_DIGESTS: dict[tuple, str] = {}


def file_digest(path: Path | str) -> str | None:
    """The sha256 of the regular file ``path`` (None when there is none), memoised per (inode, size, mtime)."""
    path = Path(path).expanduser()
    try:
        st = path.stat()
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    key = (str(path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _DIGESTS:
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                digest.update(chunk)
        _DIGESTS[key] = digest.hexdigest()
    return _DIGESTS[key]


def write_atomically(path: Path | str, data: str | bytes, *, tmp: Path | None = None) -> None:
    """Replace ``path``'s content with ``data`` in one rename (see :func:`atomic_open`)."""
    with atomic_open(path, "wb" if isinstance(data, bytes) else "w", tmp=tmp) as f:
        f.write(data)
