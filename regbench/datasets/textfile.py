"""Reading a dataset's small text files (calibration, poses, ground truth) with I/O failures as DataErrors."""

from __future__ import annotations

from pathlib import Path

from ..errors import DataError


def read_lines(path: Path, what: str, layout: str) -> list[str]:
    """The lines of the ``what`` file ``path`` (e.g. what="calibration").

    A missing file is a DataError that shows ``layout`` (the usual cause is a root or sequence in the wrong
    place); a file that is not text is a DataError calling it corrupt.
    """
    try:
        return Path(path).read_text().splitlines()
    except FileNotFoundError:
        raise DataError(f"{what} file not found: {path}\n{layout}") from None
    except UnicodeDecodeError:
        raise DataError(f"corrupt {what} file {path} (not text)") from None
