"""The sweep's terminal presentation: one progress display for the grid, the dry-run listing, the summary."""

from __future__ import annotations

from collections.abc import Iterable

from rich.console import Console
from rich.table import Table

from ..runs.store import PairResult
from ..sweep.driver import DryRunCell, Outcome, SweepProgress
from ..sweep.grid import Cell, Sweep
from .ui import BarDisplay, console, fmt, progress_bar, rate


class SweepDisplay(BarDisplay, SweepProgress):
    """Cells done / running / failed, pairs of the whole grid with pairs/s and ETA; data preparation apart."""

    def __init__(self, sweep: Sweep):
        self.sweep = sweep
        self.bar = progress_bar("{task.fields[cells]}")
        self.prep = None
        self.pairs = None
        self.cells = self.reused = self.done = self.failed = self.failed_pairs = 0
        self.running: set[Cell] = set()

    def preparing(self, cell: Cell, done: int, total: int) -> None:
        if done >= total and self.prep is None:
            return  # already prepared: nothing to show
        if self.prep is None:
            self.prep = self.bar.add_task("preparing data", total=total, rate="", cells="")
        self.bar.update(self.prep, completed=done, total=total, description=f"preparing {cell.split}")

    def start(self, cells: int, reused: int, pairs: int) -> None:
        self.cells, self.reused = cells, reused
        if reused:
            console.print(f"{reused} of {cells} cells already finished: reused")
        self.pairs = self.bar.add_task("sweep", total=pairs, rate="", cells=self._cells())

    def cell_started(self, cell: Cell) -> None:
        self.running.add(cell)
        self._refresh()

    def advance(self, cell: Cell, result: PairResult) -> None:
        self.failed_pairs += result.status != "ok"
        self.bar.update(self.pairs, advance=1)
        self._refresh()

    def cell_finished(self, outcome: Outcome) -> None:
        self.running.discard(outcome.cell)
        if outcome.state == "failed":
            self.failed += 1
            console.print(f"[red]cell failed[/red] {outcome.cell.name}: {outcome.error}")
        elif outcome.state == "done":
            self.done += 1
        if self.pairs is not None:
            self._refresh()

    def _cells(self) -> str:
        finished = self.done + self.reused
        return (f"cells {finished}/{self.cells} done, {len(self.running)} running, {self.failed} failed"
                f"{f', {self.failed_pairs} pairs failed' if self.failed_pairs else ''}")

    def _refresh(self) -> None:
        self.bar.update(self.pairs, cells=self._cells(), rate=rate(self.bar.tasks[self.pairs]))


def _table(sweep: Sweep, *tail: str, title: str) -> tuple[Table, list[str]]:
    """A table whose first columns say the cell: method, split, one column per axis, seed (where they vary)."""
    axes = [name for name, _ in sweep.cells[0].axes]
    head = ["method", "split", *axes] + (["seed"] if len({c.seed for c in sweep.cells}) > 1 else [])
    return Table(*head, *tail, title=title), axes


def _row(sweep: Sweep, cell: Cell, axes: list[str]) -> list[str]:
    values = dict(cell.axes)
    out = [cell.method, cell.split, *(str(values[a]) for a in axes)]
    return out + ([str(cell.seed)] if len({c.seed for c in sweep.cells}) > 1 else [])


def _out() -> Console:
    out = Console()
    return out if out.is_terminal else Console(width=160)  # piped: no terminal width to squeeze into


#: a longer listing streams one line per cell as it is planned, instead of one table at the end
TABLE_CELLS = 200


def print_dry_run(sweep: Sweep, cells: Iterable[DryRunCell]) -> None:
    title = (f"{sweep.path}: {len(sweep.cells)} cells ({sweep.excluded} excluded), limit "
             f"{sweep.cells[0].opts.limit or 'none'}")
    table, axes = _table(sweep, "run folder", "state", title=title)
    stream = len(sweep.cells) > TABLE_CELLS
    if stream:
        _out().print(title)
    states = {"new": 0, "done": 0, "partial": 0}
    for k, item in enumerate(cells, start=1):
        if not item.stored:
            state = "new"
        elif item.total is not None and item.stored >= item.total:
            state = "done"
        else:
            state = "partial"
        states[state] += 1
        text = {"new": "new", "done": f"done ({item.stored} pairs)",
                "partial": f"partial ({item.stored} of {item.total} pairs)"}[state]
        if stream:
            _out().print("  ".join([f"{k}.", *_row(sweep, item.cell, axes), str(item.run_dir), text]),
                         markup=False, highlight=False)
        else:
            table.add_row(*_row(sweep, item.cell, axes), str(item.run_dir), text)
    if not stream:
        _out().print(table)
    console.print(f"{states['done']} done (reused), {states['partial']} partial (continued with --resume), "
                  f"{states['new']} new; each cell is `{sweep.cells[0].command()}` with its own values")


def print_sweep_summary(sweep: Sweep, outcomes: list[Outcome]) -> None:
    table, axes = _table(sweep, "pairs", "failed", "RTE MAE cm", "RRE MAE deg", "RR %", "s/pair", "cell",
                         title=f"{sweep.path} ({len(outcomes)} cells)")
    for o in outcomes:
        m = o.summary.get("metrics", {}).get("geotransformer", {})
        paper, recall = m.get("paper", {}), m.get("recall", {})
        state = {"done": f"new: {o.new_pairs} pairs", "reused": "reused", "failed": "[red]failed[/red]"}[o.state]
        table.add_row(*_row(sweep, o.cell, axes), str(m.get("pairs", "-")),
                      str(m.get("failed", "-")), fmt(paper.get("rte_mae_m"), 100),
                      fmt(paper.get("rre_mae_deg"), 1, 3),
                      fmt(recall.get("rr"), 100, 1), fmt(m.get("time", {}).get("mean_s"), 1, 3), state)
    _out().print(table)
    console.print("RTE / RRE MAE: paper convention (per-axis Euler 'zyx', wrapped); RR: GeoTransformer thresholds")
    failed = [o for o in outcomes if o.state == "failed"]
    for o in failed:
        console.print(f"[red]failed[/red] {o.cell.name}: {o.error}")
    console.print(f"{len(outcomes) - len(failed)} of {len(outcomes)} cells finished; run folders under "
                  f"[bold]{sweep.out}[/bold]")
