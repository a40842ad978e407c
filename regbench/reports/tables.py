"""The numbers of the report tables: one tidy frame per table, built from a list of runs.

Every number comes from a metric's :meth:`~regbench.metrics.contract.Metric.report` over a run's stored pairs (the
tables are the metrics' ``tables``); this module lays the numbers out and ranks them.
Presentation (Markdown, CSV, LaTeX) lives in :mod:`regbench.reports.export`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import RegbenchError
from ..metrics.contract import Column, Metric, TableSpec, active_metrics
from ..metrics.pose_error import DEFAULT_THRESHOLDS, Thresholds
from ..runs.discovery import expand_run_dirs
from ..runs.labels import LABEL_KEY, row_name
from ..runs.store import frame_columns, pairs_provenance, read_run
from .variants import method_difference, split_groups, variant_order

__all__ = ["Column", "TableSpec", "Table", "Run", "TABLES", "SUMMARY_KEYS", "build_table", "build_tables",
           "load_runs", "provenance_by_split", "run_summary", "summary_frame", "table_specs", "unique_runs"]


@dataclass(frozen=True)
class Run:
    """One finished (or partial) run: its metadata and its pairs frame, as :func:`regbench.runs.store.read_run` gives.

    ``group`` is the column group the run's numbers go in (set by :func:`unique_runs`: the split name, with the
    differing parameters where runs of one split name ran it differently); None before that.
    """

    meta: dict[str, Any]
    pairs: pd.DataFrame
    group: str | None = None
    path: Path | None = None  # the run folder, where the run was read from one

    @property
    def run_id(self) -> str:
        return str(self.meta["run_id"])

    @property
    def method(self) -> str:
        return str(self.meta["method"])

    @property
    def split(self) -> str:
        return str(self.meta["split"])

    @property
    def label(self) -> str | None:
        label = self.meta.get(LABEL_KEY)
        return str(label) if label else None

    @property
    def row(self) -> str:
        """The run's row in the tables: its label, else its method."""
        return row_name(self.meta)

    @property
    def split_group(self) -> str:
        return self.group or self.split

    @property
    def gt_provenance(self) -> str:
        """What the stored pairs say (as ``summary.json`` does), so that a run stopped before its summary was
        written is not reported with the split's provenance where a perturbation replaced the ground truth."""
        default = str(self.meta.get("gt_provenance", "unknown"))
        if "gt_provenance" not in self.pairs:
            return default
        return pairs_provenance(self.pairs["gt_provenance"].dropna().unique(), default)


def load_runs(run_dirs: Iterable[Path | str]) -> list[Run]:
    """Read run folders into :class:`Run` objects, in the order given (which is the order of table rows); a
    folder of run folders (a sweep's output) stands for its runs, in name order. A folder given twice counts
    once. A run's id is its folder's name, or, where two folders share a name (``runs/sim/dcp`` and
    ``runs/sim-noise/dcp``), as many of its last path parts as tell them apart (``sim/dcp``, ``sim-noise/dcp``)."""
    dirs = list(dict.fromkeys(Path(d).resolve() for d in expand_run_dirs(run_dirs)))
    runs = [Run(*read_run(run_dir), path=run_dir) for run_dir in dirs]
    return [run if name == run.run_id else replace(run, meta={**run.meta, "run_id": name})
            for run, name in zip(runs, _distinct_names(dirs))]


def _distinct_names(dirs: list[Path]) -> list[str]:
    """Each folder's shortest tail of path parts that no other folder of ``dirs`` ends in."""
    depth = [1] * len(dirs)
    while True:
        names = ["/".join(d.parts[-k:]) for d, k in zip(dirs, depth)]
        clash = {n for n in names if names.count(n) > 1}
        if not clash:
            return names
        depth = [k + 1 if n in clash and k < len(d.parts) else k for d, k, n in zip(dirs, depth, names)]


def table_specs(metrics: list[Metric] | None = None) -> tuple[TableSpec, ...]:
    """The report tables of the registered metrics (plugins loaded by now included), in report order."""
    return tuple(spec for metric in (active_metrics() if metrics is None else metrics) for spec in metric.tables)


TABLES: tuple[TableSpec, ...] = table_specs()  # the built-in ones (and entry points'): paper, isotropic, ...
SUMMARY_KEYS: tuple[str, ...] = tuple(dict.fromkeys(c.key for spec in TABLES for c in spec.columns))


def _summary_keys(specs: Iterable[TableSpec]) -> list[str]:
    return list(dict.fromkeys(c.key for spec in specs for c in spec.columns))


@dataclass(frozen=True)
class Table:
    """A built table.

    ``values`` is tidy, one row per (row, split, column) that has a run: ``row, split, run_id, column, value,
    rank, mark``. ``row`` is a run's label, or its method where it has none. ``rank`` is the rank of the value as
    printed (1 = best) among the rows of that split (competition ranking: ties share it, the next one skips),
    NaN for unranked columns and NaN values; ``mark`` is ``"best"``, ``"second"`` or ``""``.
    ``rows`` and ``splits`` give the row and group order (first appearance in the runs).
    """

    spec: TableSpec
    values: pd.DataFrame
    rows: list[str]
    splits: list[str]
    synthetic: frozenset[str] = frozenset()  # splits whose ground truth is synthetic (printed with more decimals)
    published: tuple = ()  # PublishedRow objects (regbench.reports.published), printed after the measured rows

    def decimals(self, column: Column, split: str) -> int:
        return column.shown_decimals(split in self.synthetic)

    def footnotes(self) -> list[str]:
        """One footnote per published table whose rows this table shows."""
        return list(dict.fromkeys(row.table.footnote() for row in self.published))


def unique_runs(runs: Iterable[Run]) -> list[Run]:
    """The runs with repeats of the same run id dropped, each with its column :attr:`Run.group` set, the variants
    of a split in the order of their parameters (:func:`~regbench.reports.variants.variant_order`).

    Two different runs that would share a row and a column group (same label, or same method and no label, on
    the same split with the same parameters) are an error that says how to label them.
    """
    distinct: dict[str, Run] = {}
    for run in runs:
        distinct.setdefault(run.run_id, run)
    groups = split_groups(distinct.values())
    # The variants of one split in the order of their parameters (a sweep's severities in increasing order),
    # whatever the order of the folders; split names, and the runs of one variant, keep the order given.
    names = list(dict.fromkeys(run.split for run in distinct.values()))
    order = variant_order(distinct.values())
    ordered = sorted(distinct.values(), key=lambda run: (names.index(run.split), order[run.run_id]))
    seen: dict[tuple[str, str], Run] = {}
    out = []
    for run in ordered:
        run = replace(run, group=groups[run.run_id])
        key = (run.row, run.split_group)
        if key in seen:
            first = seen[key]
            differ = method_difference(first.meta, run.meta)
            what = f"label {run.label!r}" if run.label else f"method {run.method!r}"
            raise RegbenchError(
                f"runs {first.run_id!r} and {run.run_id!r} are both {what} on split {run.split_group!r}"
                + (f" (the second with {differ})" if differ else "")
                + "; a table row holds one run per split: label them, e.g. `regbench label RUN_DIR NAME` "
                  "(or `regbench run ... --label NAME`)")
        seen[key] = run
        out.append(run)
    return out


def run_summary(run: Run, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                metrics: list[Metric] | None = None) -> dict[str, Any]:
    """One run's printed numbers, in report units, keyed by the metrics' table columns (plus its identity)."""
    columns = frame_columns(run.pairs)
    out: dict[str, Any] = {"row": run.row, "method": run.method, "label": run.label or "",
                           "split": run.split_group, "run_id": run.run_id, "gt_provenance": run.gt_provenance,
                           "rr_thresholds": thresholds.label()}
    for metric in active_metrics() if metrics is None else metrics:
        out.update(metric.report(columns, thresholds))
    return out


def summary_frame(runs: Iterable[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS,
                  metrics: list[Metric] | None = None) -> pd.DataFrame:
    """One row per (table row, split group): identity, ground-truth provenance and every printed number, in
    report units. ``row`` is the label, or the method where a run has none; ``split`` the column group."""
    metrics = active_metrics() if metrics is None else metrics
    rows = [run_summary(run, thresholds, metrics) for run in unique_runs(runs)]
    keys = _summary_keys(table_specs(metrics))
    return pd.DataFrame(rows, columns=["row", "method", "label", "split", "run_id", "gt_provenance", *keys,
                                       "rr_thresholds"])


def _marks(values: pd.Series, column: Column, decimals: int | None = None) -> tuple[pd.Series, pd.Series]:
    """Competition ranks (1, 1, 3, ...) of the printed values of one split and column, and the marks they earn.

    Ranking the rounded values makes equal-looking numbers share a mark; with competition ranks a value is
    "second" only when exactly one value beats it. Best is marked only when the values differ; second only when
    at least three methods have a value (with two, "second" is merely "last"). NaN is never ranked.
    """
    if column.better is None:
        return pd.Series(np.nan, index=values.index), pd.Series("", index=values.index)
    shown = values.astype(np.float64).round(column.decimals if decimals is None else decimals)
    rank = shown.rank(method="min", ascending=column.better == "lower")
    valid = int(shown.notna().sum())
    distinct = int(shown.nunique(dropna=True))
    mark = pd.Series("", index=values.index)
    if distinct >= 2:
        mark[rank == 1] = "best"
        if valid >= 3:
            mark[rank == 2] = "second"
    return rank, mark


def build_table(summary: pd.DataFrame, spec: TableSpec) -> Table:
    """Lay one table out from a :func:`summary_frame`."""
    if "row" not in summary:
        summary = summary.assign(row=summary["method"])
    long = summary.melt(id_vars=["row", "split", "run_id"], value_vars=[c.key for c in spec.columns],
                        var_name="column", value_name="value")
    long["value"] = long["value"].astype(np.float64)
    long["rank"] = np.nan
    long["mark"] = ""
    provenance = summary.get("gt_provenance", pd.Series("", index=summary.index)).astype(str)
    synthetic = frozenset(summary.loc[provenance.str.contains("synthetic"), "split"])
    for column in spec.columns:
        for split, index in long[long["column"] == column.key].groupby("split").groups.items():
            rank, mark = _marks(long.loc[index, "value"], column, column.shown_decimals(split in synthetic))
            long.loc[index, "rank"] = rank
            long.loc[index, "mark"] = mark
    return Table(spec, long, list(dict.fromkeys(summary["row"])), list(dict.fromkeys(summary["split"])),
                 synthetic)


def build_tables(runs: Iterable[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 published: list | None = None) -> list[Table]:
    """The report tables of the given runs: every metric's (paper accuracy, isotropic accuracy, recall, compute,
    then the 3DMatch recall and plugin metrics' tables where some run has a number for them); ``published``
    values (:func:`regbench.reports.published.published_values`) add rows where their split and convention
    match."""
    from .published import rows_for

    metrics = active_metrics()
    summary = summary_frame(runs, thresholds, metrics)
    tables = []
    for metric in metrics:
        for spec in metric.tables:
            # e.g. the indoor recall exists only for 3DMatch-style runs: an outdoor report prints no empty table
            if not (metric.always_reported or summary[[c.key for c in spec.columns]].notna().to_numpy().any()):
                continue
            table = build_table(summary, spec)
            if published:
                rows = rows_for(spec.name, [c.key for c in spec.columns], table.splits, published, thresholds)
                table = replace(table, published=tuple(rows))
            tables.append(table)
    return tables


def provenance_by_split(runs: Iterable[Run]) -> dict[str, str]:
    """Ground-truth provenance of each split, saying so when its runs disagree."""
    by_split: dict[str, dict[str, list[str]]] = {}
    for run in unique_runs(runs):
        provenance = run.gt_provenance
        by_split.setdefault(run.split_group, {}).setdefault(provenance, []).append(run.run_id)
    out = {}
    for split, kinds in by_split.items():
        if len(kinds) == 1:
            out[split] = next(iter(kinds))
        else:
            listed = "; ".join(f"{kind} ({', '.join(ids)})" for kind, ids in kinds.items())
            out[split] = f"runs disagree: {listed}"
    return out
