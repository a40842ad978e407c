"""Terminal presentation with rich: progress bars, the end-of-run summary, listings."""

from __future__ import annotations

import shlex
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from ..runs.folder import Progress as RunProgress
from ..runs.folder import RunResult

console = Console(stderr=True)


def progress_bar(counts: str) -> Progress:
    """The one bar layout: description, bar, n/total, rate, ``counts`` (a field template), elapsed, ETA. Redrawn ten
    times a second on a terminal only: elsewhere (a pipe, a log file) rich prints the bar once, when it stops, and
    its refresh thread only rebuilt the table, 1.5 % of a CPU taken from the workers."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]}"), TextColumn(counts), TimeElapsedColumn(), TextColumn("ETA"),
                    TimeRemainingColumn(), console=console, transient=False, auto_refresh=console.is_terminal)


class BarDisplay:
    """A live rich bar for the length of a ``with`` block (``stop`` ends it early, before a last message)."""

    bar: Progress

    def __enter__(self):
        self.bar.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        self.bar.stop()


def rate(task) -> str:
    """A task's pairs per second, once rich has measured it."""
    speed = task.finished_speed or task.speed
    return f"{speed:.2f} pairs/s" if speed else ""


class RichProgress(BarDisplay, RunProgress):
    """Progress bars for data preparation and for pairs (with pairs/s and ETA)."""

    def __init__(self, title: str):
        self.title = title
        self.bar = progress_bar("failed {task.fields[failed]}")
        self.prep_task = None
        self.refine_task = None
        self.pair_task = None
        self.failed = 0

    def preparing(self, done: int, total: int) -> None:
        self._side_task("prep_task", "simulating scans", done, total)

    def refining(self, done: int, total: int) -> None:
        self._side_task("refine_task", "refining ground truth (ICP)", done, total)

    def _side_task(self, slot: str, description: str, done: int, total: int) -> None:
        if getattr(self, slot) is None:
            if done >= total:  # nothing to do (the scans or the refined ground truth come from the cache): no bar
                return
            setattr(self, slot, self.bar.add_task(description, total=total, rate="", failed="-"))
        self.bar.update(getattr(self, slot), completed=done, total=total)

    def start(self, total: int, already_done: int) -> None:
        if already_done:
            console.print(f"resuming: {already_done} of {total} pairs already done")
        self.pair_task = self.bar.add_task(self.title, total=total, completed=already_done, rate="", failed=0)

    def advance(self, result) -> None:
        self.failed += result.status != "ok"
        self.bar.update(self.pair_task, advance=1, failed=self.failed)
        self.bar.update(self.pair_task, rate=rate(self.bar.tasks[self.pair_task]))


def fmt(value: float | None, scale: float = 1.0, digits: int = 2) -> str:
    """A number for a table; NaN and None (nothing measured) print as '-'."""
    return "-" if value is None or value != value else f"{value * scale:.{digits}f}"


#: The terminal summary's columns: (header, report column key, summary section, summary key, scale).
SUMMARY_COLUMNS = (("RTE MAE cm", "paper_rte_mae_cm", "paper", "rte_mae_m", 100),
                   ("RTE RMSE cm", "paper_rte_rmse_cm", "paper", "rte_rmse_m", 100),
                   ("RRE MAE deg", "paper_rre_mae_deg", "paper", "rre_mae_deg", 1),
                   ("RRE RMSE deg", "paper_rre_rmse_deg", "paper", "rre_rmse_deg", 1),
                   ("RR %", "rr_pct", "recall", "rr", 100),
                   ("RTE median cm", "iso_rte_median_cm", "isotropic", "rte_median_m", 100),
                   ("time/pair s", "time_mean_s", "time", "mean_s", 1))


def report_decimals(key: str, synthetic: bool) -> int:
    """The precision the report prints a column at (the metric's table column), so both say the same number."""
    from ..metrics.contract import active_metrics

    for metric in active_metrics():
        for spec in metric.tables:
            for column in spec.columns:
                if column.key == key:
                    return column.shown_decimals(synthetic)
    return 3


def print_summary(result: RunResult) -> None:
    metrics = result.summary["metrics"]["geotransformer"]
    meta = result.summary["meta"]
    name = f"{meta['label']} ({meta['method']})" if meta.get("label") else meta["method"]
    table = Table(title=f"{name} on {meta['split']} ({metrics['pairs']} pairs, {metrics['failed']} failed)")
    synthetic = "synthetic" in str(meta.get("gt_provenance", ""))
    cells = []
    for header, key, section, value, scale in SUMMARY_COLUMNS:
        table.add_column(header, justify="right")
        number = metrics.get(section, {}).get(value, float("nan"))
        cells.append(fmt(number, scale, report_decimals(key, synthetic)))
    table.add_row(*cells)
    Console().print(table)
    recall = metrics["recall"]
    console.print("RTE / RRE MAE, RMSE: paper convention (per-axis Euler 'zyx', wrapped); RR: "
                  f"RRE < {recall['thresholds']['rot_deg']:g} deg and RTE < {recall['thresholds']['trans_m']:g} m; "
                  "at the report's precision")
    if meta.get("untrained_pairs"):
        console.print(f"[bold yellow]warning:[/] {meta['untrained_pairs']} of {metrics['pairs']} pairs ran with random "
                      f"(untrained) weights; the report marks this run's row \"(untrained)\"")
    if result.complete:
        console.print(f"the run is complete: all {result.skipped_pairs} pairs were stored already; nothing was run")
    else:
        console.print(f"{result.new_pairs} pairs evaluated, {result.skipped_pairs} already done")
    console.print(f"run folder: [bold]{result.run_dir}[/bold]")
    console.print(f"report: regbench report {shlex.quote(str(result.run_dir))}", highlight=False, soft_wrap=True)


@contextmanager
def side_bar(description: str):
    """A transient bar for one long step; yields ``step(done, total)``. Nothing is drawn when there is no work."""
    bar = Progress(TextColumn(description), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("ETA"), TimeRemainingColumn(), console=console, transient=True)
    task = None

    def step(done: int, total: int) -> None:
        nonlocal task
        if task is None:
            if done >= total:
                return
            task = bar.add_task(description, total=total)
        bar.update(task, completed=done, total=total)

    with bar:
        yield step
