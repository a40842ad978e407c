"""Which run folders a path holds, and in what order (:func:`expand_run_dirs`, what ``regbench report`` and
``regbench label`` read).

A sweep keeps its grid's order beside its cells: ``<out>/sweep.json`` lists the cells' run folders in the order
of the sweep file (methods, then splits, then the axes' values, then seeds), so that ``regbench report <out>/``
lays its rows and column groups out as the file does, not in the order of the folders' hashed names.

Each sweep into a folder writes it again, its own cells first and then those of earlier sweeps that it does not
have (so a reordered sweep file reorders the report). Written whole (a temporary file renamed into place): a
sweep killed while writing it leaves the previous one. Imports nothing heavy: ``regbench report`` reads it.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable
from pathlib import Path

from ..errors import RegbenchError
from ..files import atomic_write_text

ORDER_FILE = "sweep.json"


def write_order(out: Path, run_dirs: Iterable[Path], sweep_file: Path | str) -> None:
    """Record ``run_dirs`` (the cells' folders, under ``out``) as the folder's order, earlier sweeps' after."""
    out = Path(out)
    names = [Path(d).name for d in run_dirs]
    mine = set(names)
    earlier = [n for n in read_order(out, warn=False) if n not in mine]
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / ORDER_FILE, json.dumps({"sweep": str(sweep_file), "runs": names + earlier}, indent=1)
                          + "\n")
    except OSError as exc:
        raise RegbenchError(f"cannot write the sweep's cells into {out}: {exc.strerror or exc}") from None


def read_order(folder: Path, warn: bool = True) -> list[str]:
    """The run folder names ``folder/sweep.json`` lists, in its order; [] where there is none (or, with a warning,
    where it cannot be read: the report then uses the folders' name order)."""
    path = Path(folder) / ORDER_FILE
    try:
        runs = json.loads(path.read_text())["runs"]
        if not (isinstance(runs, list) and all(isinstance(name, str) for name in runs)):
            raise ValueError("'runs' is not a list of folder names")
        return runs
    except FileNotFoundError:
        return []
    except (OSError, ValueError, KeyError, TypeError) as exc:
        if warn:
            warnings.warn(f"{path} is unreadable ({exc}); its runs are read in name order", stacklevel=2)
        return []


def in_grid_order(folder: Path, children: list[Path]) -> list[Path]:
    """``children`` (run folders in ``folder``, in name order) with those that ``folder``'s order lists first, in
    its order; the others after them, in name order."""
    place = {name: k for k, name in enumerate(read_order(folder))}
    return sorted(children, key=lambda child: (place.get(child.name, len(place)), child.name))


def expand_run_dirs(paths: Iterable[Path | str]) -> list[Path]:
    """Run folders from the paths given: a run folder stands for itself, a folder of run folders (a sweep's
    output) for its run folders, in the sweep file's order where a sweep recorded it
    (:mod:`regbench.runs.discovery`), else in name order. Anything else is an error that says what a run folder is."""
    from .store import DB_NAME

    out: list[Path] = []
    for path in map(Path, paths):
        if not path.exists():
            raise RegbenchError(f"{path} does not exist (a run folder, or a sweep's folder of run folders)")
        if (path / DB_NAME).is_file():
            out.append(path)
            continue
        children = sorted(p for p in path.iterdir() if (p / DB_NAME).is_file()) if path.is_dir() else []
        if not children:
            raise RegbenchError(f"{path} is not a regbench run folder (no {DB_NAME}) nor a folder of run folders "
                                f"(a sweep's output); make one with `regbench run`")
        out.extend(in_grid_order(path, children))
    return out
