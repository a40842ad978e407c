"""The numbers of the report tables: one tidy frame per table, built from a list of runs.

Every number comes from a metric's :meth:`~regbench.metric.Metric.report` over a run's stored pairs (the
tables are the metrics' ``tables``); this module lays the numbers out and ranks them.
Presentation (Markdown, CSV, LaTeX) lives in :mod:`regbench.reports.export`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import RegbenchError
from ..metric import Column, Metric, TableSpec, active_metrics
from ..metrics import THRESHOLD_PRESETS, Thresholds
from ..store import frame_columns, pairs_provenance, read_run

__all__ = ["Column", "TableSpec", "Table", "Run", "TABLES", "SUMMARY_KEYS", "build_table", "build_tables",
           "load_runs", "provenance_by_split", "run_summary", "summary_frame", "table_specs", "unique_runs"]


@dataclass(frozen=True)
class Run:
    """One finished (or partial) run: its metadata and its pairs frame, as :func:`regbench.store.read_run` gives."""

    meta: dict[str, Any]
    pairs: pd.DataFrame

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
    def gt_provenance(self) -> str:
        """What the stored pairs say (as ``summary.json`` does), so that a run stopped before its summary was
        written is not reported with the split's provenance where a perturbation replaced the ground truth."""
        default = str(self.meta.get("gt_provenance", "unknown"))
        if "gt_provenance" not in self.pairs:
            return default
        return pairs_provenance(self.pairs["gt_provenance"], default)


def load_runs(run_dirs: Iterable[Path | str]) -> list[Run]:
    """Read run folders into :class:`Run` objects, in the order given (which is the order of table rows)."""
    return [Run(*read_run(run_dir)) for run_dir in run_dirs]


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

    ``values`` is tidy, one row per (method, split, column) that has a run: ``method, split, run_id, column,
    value, rank, mark``. ``rank`` is the rank of the value as printed (1 = best) among the methods of that
    split (competition ranking: ties share it, the next one skips), NaN for unranked columns and NaN values;
    ``mark`` is ``"best"``, ``"second"`` or ``""``.
    ``methods`` and ``splits`` give the row and group order (first appearance in the runs).
    """

    spec: TableSpec
    values: pd.DataFrame
    methods: list[str]
    splits: list[str]


def unique_runs(runs: Iterable[Run]) -> list[Run]:
    """The runs with repeats of the same run id dropped; two different runs of one (method, split), or two runs
    whose split of the same name had different parameters, are an error."""
    seen: dict[tuple[str, str], Run] = {}
    split_configs: dict[str, Run] = {}
    out = []
    for run in runs:
        key = (run.method, run.split)
        config = _split_parameters(run)
        first = split_configs.setdefault(run.split, run) if config is not None else run
        if _split_parameters(first) != config:
            raise RegbenchError(f"runs {first.run_id!r} and {run.run_id!r} both say split {run.split!r} but ran it with "
                                f"different parameters (-s, --perturb or a different split file); their numbers "
                                f"cannot share a column: report them separately")
        if key in seen:
            if seen[key].run_id == run.run_id:
                continue
            raise RegbenchError(f"runs {seen[key].run_id!r} and {run.run_id!r} are both method {run.method!r} on "
                                f"split {run.split!r}; a report takes one run per (method, split)")
        seen[key] = run
        out.append(run)
    return out


def _split_parameters(run: Run) -> dict[str, Any] | None:
    """The resolved split a run recorded, less its description (which changes no number); None if not recorded."""
    config = run.meta.get("split_config")
    return None if config is None else {k: v for k, v in config.items() if k != "description"}


def run_summary(run: Run, thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"],
                metrics: list[Metric] | None = None) -> dict[str, Any]:
    """One run's printed numbers, in report units, keyed by the metrics' table columns (plus its identity)."""
    columns = frame_columns(run.pairs)
    out: dict[str, Any] = {"method": run.method, "split": run.split, "run_id": run.run_id,
                           "gt_provenance": run.gt_provenance, "rr_thresholds": thresholds.label()}
    for metric in active_metrics() if metrics is None else metrics:
        out.update(metric.report(columns, thresholds))
    return out


def summary_frame(runs: Iterable[Run], thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"],
                  metrics: list[Metric] | None = None) -> pd.DataFrame:
    """One row per (method, split): identity, ground-truth provenance and every printed number, in report units."""
    metrics = active_metrics() if metrics is None else metrics
    rows = [run_summary(run, thresholds, metrics) for run in unique_runs(runs)]
    keys = _summary_keys(table_specs(metrics))
    return pd.DataFrame(rows, columns=["method", "split", "run_id", "gt_provenance", *keys, "rr_thresholds"])


def _marks(values: pd.Series, column: Column) -> tuple[pd.Series, pd.Series]:
    """Competition ranks (1, 1, 3, ...) of the printed values of one split and column, and the marks they earn.

    Ranking the rounded values makes equal-looking numbers share a mark; with competition ranks a value is
    "second" only when exactly one value beats it. Best is marked only when the values differ; second only when
    at least three methods have a value (with two, "second" is merely "last"). NaN is never ranked.
    """
    if column.better is None:
        return pd.Series(np.nan, index=values.index), pd.Series("", index=values.index)
    shown = values.astype(np.float64).round(column.decimals)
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
    long = summary.melt(id_vars=["method", "split", "run_id"], value_vars=[c.key for c in spec.columns],
                        var_name="column", value_name="value")
    long["value"] = long["value"].astype(np.float64)
    long["rank"] = np.nan
    long["mark"] = ""
    for column in spec.columns:
        for _, index in long[long["column"] == column.key].groupby("split").groups.items():
            rank, mark = _marks(long.loc[index, "value"], column)
            long.loc[index, "rank"] = rank
            long.loc[index, "mark"] = mark
    return Table(spec, long, list(dict.fromkeys(summary["method"])), list(dict.fromkeys(summary["split"])))


def build_tables(runs: Iterable[Run], thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"]) -> list[Table]:
    """The report tables of the given runs: every metric's (paper accuracy, isotropic accuracy, recall, compute,
    then the 3DMatch recall and plugin metrics' tables where some run has a number for them)."""
    metrics = active_metrics()
    summary = summary_frame(runs, thresholds, metrics)
    # e.g. the indoor recall exists only for 3DMatch-style runs: an outdoor report does not print an empty table
    return [build_table(summary, spec) for metric in metrics for spec in metric.tables
            if metric.always_reported or summary[[c.key for c in spec.columns]].notna().to_numpy().any()]


def provenance_by_split(runs: Iterable[Run]) -> dict[str, str]:
    """Ground-truth provenance of each split, saying so when its runs disagree."""
    by_split: dict[str, dict[str, list[str]]] = {}
    for run in unique_runs(runs):
        provenance = run.gt_provenance
        by_split.setdefault(run.split, {}).setdefault(provenance, []).append(run.run_id)
    out = {}
    for split, kinds in by_split.items():
        if len(kinds) == 1:
            out[split] = next(iter(kinds))
        else:
            listed = "; ".join(f"{kind} ({', '.join(ids)})" for kind, ids in kinds.items())
            out[split] = f"runs disagree: {listed}"
    return out
