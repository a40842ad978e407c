"""Terminal presentation with rich: progress bars, the end-of-run summary, listings."""

from __future__ import annotations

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


def print_summary(result: RunResult) -> None:
    metrics = result.summary["metrics"]["geotransformer"]
    meta = result.summary["meta"]
    name = f"{meta['label']} ({meta['method']})" if meta.get("label") else meta["method"]
    table = Table(title=f"{name} on {meta['split']} ({metrics['pairs']} pairs, {metrics['failed']} failed)")
    for column in ("RTE MAE cm", "RTE RMSE cm", "RRE MAE deg", "RRE RMSE deg", "RR %", "RTE median cm",
                   "time/pair s"):
        table.add_column(column, justify="right")
    paper, iso, recall = metrics["paper"], metrics["isotropic"], metrics["recall"]
    table.add_row(fmt(paper["rte_mae_m"], 100), fmt(paper["rte_rmse_m"], 100), fmt(paper["rre_mae_deg"], 1, 3),
                  fmt(paper["rre_rmse_deg"], 1, 3), fmt(recall["rr"], 100, 1), fmt(iso["rte_median_m"], 100),
                  fmt(metrics.get("time", {}).get("mean_s", float("nan")), 1, 3))
    Console().print(table)
    console.print("RTE / RRE MAE, RMSE: paper convention (per-axis Euler 'zyx', wrapped); RR: "
                  f"RRE < {recall['thresholds']['rot_deg']:g} deg and RTE < {recall['thresholds']['trans_m']:g} m")
    console.print(f"{result.new_pairs} pairs evaluated, {result.skipped_pairs} already done")
    console.print(f"run folder: [bold]{result.run_dir}[/bold]")


def print_listing(what: str) -> None:
    """``regbench list``: one row per name, with what it needs or the defaults it can be given."""
    from .. import config as cfg
    from ..registry import methods, metrics, perturbations

    out = Console()
    if not out.is_terminal:  # piped into a file or a pager: no terminal width to fit, so do not squeeze
        out = Console(width=140)
    if what == "splits":
        from ..split import builtin_splits, read_split_file

        table = Table("split", "recipe (dataset / protocol / perturbations)", "description")
        table.columns[0].no_wrap = True
        for name in builtin_splits():
            _, raw = read_split_file(name)
            perturb = " + ".join(p.get("name", "?") for p in raw.get("perturb", []))
            recipe = f"{raw.get('dataset', {}).get('name', '?')} / {raw.get('protocol', {}).get('name', '?')}"
            table.add_row(name, recipe + (f" / {perturb}" if perturb else ""), raw.get("description", ""))
        out.print(table)
        return
    if what == "metrics":
        table = Table("metric", "description", "per-pair columns")
        table.columns[0].no_wrap = True
        for name in metrics.ordered_names():
            try:
                cls = metrics.get(name)
                table.add_row(name, cls.description, ", ".join(cls.columns) or "-")
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not hide the others
                table.add_row(name, f"[red]cannot load: {exc}[/red]", "")
        out.print(table)
        return
    registry = methods if what == "methods" else perturbations
    how = "-o key=value" if what == "methods" else "NAME:key=value"
    table = Table(what[:-1], "description", f"defaults (override with {how})")
    table.columns[0].no_wrap = True
    for name in registry.names():
        try:
            cls = registry.get(name)
            defaults = ", ".join(f"{k}={v}" for k, v in cfg.describe(cls.Config).items()) or "-"
            table.add_row(name, cls.description, defaults)
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not hide the others
            table.add_row(name, f"[red]cannot load: {exc}[/red]", "")
    out.print(table)
