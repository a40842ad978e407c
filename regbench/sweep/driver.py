"""Run a sweep's cells on an engine. The driver (this process) is the only writer of every cell's store: engines
compute rows and hand them back; a cell's folder is exactly what ``regbench run`` would have written.

Engines yield events in the order things happen: ``("start", folder, None)`` just before a cell's first pair is
handed out (the driver then opens its store and records the session), ``("row", folder, result)`` for each
finished pair (a :class:`~regbench.runs.store.PairResult`), ``("failed", folder, message)`` when a cell cannot go on (a data error: the cell fails alone).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..engine.runner import RunPlan, plan_run
from ..errors import RegbenchError
from ..runs.discovery import write_order
from ..runs.folder import Progress, RunFolder, stored_ids, write_outputs
from ..runs.store import PairResult
from .grid import Cell, Sweep


class SweepProgress:
    """Callbacks for one display of the whole grid; the defaults do nothing."""

    def preparing(self, cell: Cell, done: int, total: int) -> None: ...
    def start(self, cells: int, reused: int, pairs: int) -> None: ...
    def cell_started(self, cell: Cell) -> None: ...
    def advance(self, cell: Cell, result: PairResult) -> None: ...
    def cell_finished(self, outcome: Outcome) -> None: ...


@dataclass
class Outcome:
    """What became of a cell: ``done`` (this sweep finished it), ``reused`` (already finished) or ``failed``."""

    cell: Cell
    run_dir: Path
    state: str
    new_pairs: int = 0
    error: str | None = None
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass
class DryRunCell:
    cell: Cell
    run_dir: Path
    stored: int  # pairs already in the folder
    total: int | None  # the cell's pairs, listed only where some are stored (new cells read no data)


def plan_cells(sweep: Sweep) -> list[tuple[Cell, RunPlan]]:
    """Validate every cell (method options, split parameters, perturbations) and name its run folder."""
    return list(iter_plans(sweep))


def iter_plans(sweep: Sweep) -> Iterator[tuple[Cell, RunPlan]]:
    """:func:`plan_cells` one cell at a time (a listing can show each as soon as it is planned)."""
    seen = {}
    for cell in sweep.cells:
        try:
            plan = plan_run(cell.opts, runs_dir=sweep.out)
        except RegbenchError as exc:
            raise RegbenchError(f"{sweep.path}: cell {cell.name}: {exc}") from None
        if plan.run_dir in seen:
            raise RegbenchError(f"{sweep.path}: cells {seen[plan.run_dir]} and {cell.name} are the same run "
                                f"({plan.run_dir}); drop one")
        seen[plan.run_dir] = cell.name
        yield cell, plan


def dry_run(sweep: Sweep) -> list[DryRunCell]:
    """The cells, their run folders and how much of each is stored; reads no scans for new cells."""
    return list(iter_dry_run(sweep))


def iter_dry_run(sweep: Sweep) -> Iterator[DryRunCell]:
    """:func:`dry_run` one cell at a time, as each is planned."""
    for cell, plan in iter_plans(sweep):
        stored = len(stored_ids(plan.run_dir, plan.fingerprint))
        total = len(RunFolder(plan).specs) if stored else None
        yield DryRunCell(cell, plan.run_dir, stored, total)


class _CellProgress(Progress):
    """A cell's run callbacks, forwarded to the grid's display."""

    def __init__(self, cell: Cell, grid: SweepProgress):
        self.cell, self.grid = cell, grid

    def preparing(self, done: int, total: int) -> None:
        self.grid.preparing(self.cell, done, total)

    def advance(self, result: PairResult) -> None:
        self.grid.advance(self.cell, result)


def run_sweep(sweep: Sweep, engine, resume: bool = False, progress: SweepProgress | None = None) -> list[Outcome]:
    """Run every cell not finished yet; a finished cell (by ``sweep`` or ``run``) is reused as it is."""
    progress = progress or SweepProgress()
    outcomes: dict[int, Outcome] = {}
    index: dict[int, int] = {}  # id(folder) -> the cell's position in the grid
    todo: list[RunFolder] = []
    interrupted = []
    planned = plan_cells(sweep)
    write_order(sweep.out, [plan.run_dir for _, plan in planned], sweep.path)  # the report's rows and columns
    for k, (cell, plan) in enumerate(planned):
        try:
            folder = RunFolder(plan, _CellProgress(cell, progress))
        except RegbenchError as exc:  # the cell's data cannot be read: it fails alone
            outcomes[k] = Outcome(cell, plan.run_dir, "failed", error=str(exc))
            continue
        index[id(folder)] = k
        if not folder.todo:
            outcomes[k] = Outcome(cell, plan.run_dir, "reused", summary=_summary(plan.run_dir, len(folder.done)))
        else:
            todo.append(folder)
            if folder.done:
                interrupted.append(folder)
    if interrupted and not resume:
        first = interrupted[0]
        raise RegbenchError(f"{len(interrupted)} cells were interrupted (first: {first.plan.run_dir}, "
                            f"{len(first.done)} of {len(first.specs)} pairs stored): add --resume to continue them")
    progress.start(len(sweep.cells), sum(o.state == "reused" for o in outcomes.values()),
                   sum(len(f.todo) for f in todo))
    for outcome in outcomes.values():
        progress.cell_finished(outcome)
    left = {id(f): len(f.todo) for f in todo}
    begun: list[RunFolder] = []
    engine.start()
    try:
        for event, folder, payload in engine.run(todo):
            k = index[id(folder)]
            if k in outcomes:  # a failed cell's pairs still in flight
                continue
            cell = sweep.cells[k]
            if event == "start":
                folder.begin()
                begun.append(folder)
                progress.cell_started(cell)
            elif event == "row":
                folder.add(payload)
                left[id(folder)] -= 1
                if not left[id(folder)]:
                    result = folder.finish()
                    begun.remove(folder)
                    outcomes[k] = Outcome(cell, result.run_dir, "done", result.new_pairs, summary=result.summary)
                    progress.cell_finished(outcomes[k])
            elif event == "failed":
                folder.abort()
                begun.remove(folder)
                outcomes[k] = Outcome(cell, folder.plan.run_dir, "failed", error=payload)
                progress.cell_finished(outcomes[k])
    finally:
        engine.close()
        for folder in begun:  # interrupted: every stored pair stays, --resume continues
            folder.abort()
    return [outcomes[k] for k in sorted(outcomes)]


def _summary(run_dir: Path, pairs: int) -> dict[str, Any]:
    """A finished cell's summary.json, rewritten from its store where a kill came between its last pair and it."""
    try:
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
        if summary["metrics"]["geotransformer"]["pairs"] == pairs:
            return summary
    except (OSError, ValueError, KeyError):
        pass
    return write_outputs(run_dir)
