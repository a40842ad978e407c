"""Where the harness may put a run folder or a report, so that one never writes over another's files.

- A report is never written over a results store (any SQLite file), nor over a run or sweep folder's own files
  (store, lock, ``pairs.csv``, ``summary.json``, ``sweep.json``), wherever a link or ``..`` in its path points.
- A run folder inside a sweep's folder must be one of that sweep's cells (``sweep.json`` lists it): another
  run there would stand in the sweep's report in place of, or beside, its cells.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import RegbenchError
from .discovery import ORDER_FILE, read_order
from .store import DB_NAME

#: the files a run folder (or a sweep's folder) is made of
OWN_FILES = frozenset({DB_NAME, f"{DB_NAME}-wal", f"{DB_NAME}-shm", f"{DB_NAME}-journal", ".lock", "pairs.csv",
                       "summary.json", ORDER_FILE})
_SQLITE_MAGIC = b"SQLite format 3\0"


def is_run_folder(folder: Path) -> bool:
    return (Path(folder) / DB_NAME).is_file()


def is_sweep_folder(folder: Path) -> bool:
    return (Path(folder) / ORDER_FILE).is_file()


def check_report_target(out: Path) -> None:
    """Refuse a report path that is a store or a run or sweep folder's own file (after links are resolved)."""
    target = Path(out).resolve()
    if target.is_file():
        try:
            with open(target, "rb") as f:
                magic = f.read(len(_SQLITE_MAGIC))
        except OSError:
            magic = b""
        if magic == _SQLITE_MAGIC:
            raise RegbenchError(f"--out {out} is a results store: a report never replaces one; choose another --out")
    folder = target.parent
    if target.name in OWN_FILES and (is_run_folder(folder) or is_sweep_folder(folder)) or \
            target.name.startswith(DB_NAME):
        raise RegbenchError(f"--out {out} is one of the run folder {folder}'s own files: a report never replaces "
                            f"them; write it beside the run folder (e.g. --out report.md)")


def check_run_place(run_dir: Path) -> None:
    """Refuse a run folder inside a sweep's folder unless the sweep lists it as one of its cells."""
    run_dir = Path(run_dir).resolve()
    parent = run_dir.parent
    if is_sweep_folder(run_dir):
        raise RegbenchError(f"{run_dir} is a sweep's folder (it has {ORDER_FILE}): a run goes into a folder of its "
                            f"own; choose another --out")
    if is_sweep_folder(parent) and run_dir.name not in read_order(parent, warn=False):
        raise RegbenchError(f"{run_dir} is inside the sweep folder {parent} but is none of its cells: a run there "
                            f"would join that sweep's report; choose an --out outside it")
