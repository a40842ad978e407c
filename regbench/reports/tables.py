"""The numbers of the report tables: one tidy frame per table, built from a list of runs.

Every number comes from a metric's :meth:`~regbench.metrics.contract.Metric.report` over a run's stored pairs (the
tables are the metrics' ``tables``); this module lays the numbers out and ranks them.
Presentation (Markdown, CSV, LaTeX) lives in :mod:`regbench.reports.export`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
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
from .paired import TIE_MARK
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
        cache = self.__dict__.setdefault("_cache", {})  # asked for per table cell: read the pairs once
        if "gt_provenance" not in cache:
            default = str(self.meta.get("gt_provenance", "unknown"))
            cache["gt_provenance"] = (default if "gt_provenance" not in self.pairs else
                                      pairs_provenance(self.pairs["gt_provenance"].dropna().unique(), default))
        return cache["gt_provenance"]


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
    rank, mark`` (and, from :func:`row_frame`, ``lo, hi, std, seeds``; after :func:`significance`, ``p_holm``).
    ``row`` is a run's label, or its method where it has none. ``rank`` is the rank of the value as printed
    (1 = best) among the rows of that split (competition ranking: ties share it, the next one skips), NaN for
    unranked columns and NaN values; ``mark`` is ``"best"``, ``"tie"`` (not significantly worse than the best)
    or ``""``.
    ``rows`` and ``splits`` give the row and group order (first appearance in the runs).
    """

    spec: TableSpec
    values: pd.DataFrame
    rows: list[str]
    splits: list[str]
    synthetic: frozenset[str] = frozenset()  # splits whose ground truth is synthetic (printed with more decimals)
    published: tuple = ()  # PublishedRow objects (regbench.reports.published), printed after the measured rows
    notes: tuple[str, ...] = ()  # how the marks were decided, and the comparisons too small for a test
    reference: tuple = ()  # (name, {(split, key): text}) rows never ranked: the identity's recall, the floor

    def decimals(self, column: Column, split: str) -> int:
        return column.shown_decimals(split in self.synthetic)

    def footnotes(self) -> list[str]:
        """The marks' footnote, then one per published table whose rows this table shows."""
        return [*self.notes, *dict.fromkeys(row.table.footnote() for row in self.published)]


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
            if not differ and run.method == first.method and _seeds(out, key).isdisjoint({run.meta.get("seed", 0)}):
                out.append(run)  # another seed of the same row: one row, mean and spread over the seeds
                continue
            what = f"label {run.label!r}" if run.label else f"method {run.method!r}"
            raise RegbenchError(
                f"runs {first.run_id!r} and {run.run_id!r} are both {what} on split {run.split_group!r}"
                + (f" (the second with {differ})" if differ else "")
                + "; a table row holds one run per split and seed: label them, e.g. `regbench label RUN_DIR NAME` "
                  "(or `regbench run ... --label NAME`)")
        seen[key] = run
        out.append(run)
    return out


def _seeds(runs: list[Run], key: tuple[str, str]) -> set:
    return {run.meta.get("seed", 0) for run in runs if (run.row, run.split_group) == key}


def run_summary(run: Run, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                metrics: list[Metric] | None = None) -> dict[str, Any]:
    """One run's printed numbers, in report units, keyed by the metrics' table columns (plus its identity)."""
    metrics = active_metrics() if metrics is None else metrics
    # only the metrics' own columns: the 24 transform columns would triple the conversion's cost
    needed = ["pair_id", "status", *dict.fromkeys(c for m in metrics for c in m.columns)]
    columns = frame_columns(run.pairs[[c for c in needed if c in run.pairs]])
    out: dict[str, Any] = {"row": run.row, "method": run.method, "label": run.label or "",
                           "split": run.split_group, "run_id": run.run_id, "gt_provenance": run.gt_provenance,
                           "rr_thresholds": thresholds.label()}
    for metric in metrics:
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
    """Competition ranks (1, 1, 3, ...) of the printed values of one split and column, and the best mark.

    Ranking the rounded values makes equal-looking numbers share the mark; best is marked only when the values
    differ. NaN is never ranked. Which other rows are not significantly worse than the best is the paired
    tests' to say (:func:`build_tables`), not the order of the printed values.
    """
    if column.better is None:
        return pd.Series(np.nan, index=values.index), pd.Series("", index=values.index)
    shown = values.astype(np.float64).round(column.decimals if decimals is None else decimals)
    rank = shown.rank(method="min", ascending=column.better == "lower")
    distinct = int(shown.nunique(dropna=True))
    mark = pd.Series("", index=values.index)
    if distinct >= 2:
        mark[rank == 1] = "best"
    return rank, mark


_EXTRA = ("lo", "hi", "std", "seeds")


def build_table(summary: pd.DataFrame, spec: TableSpec, unranked: Iterable[str] = ()) -> Table:
    """Lay one table out from a :func:`summary_frame` (or :func:`row_frame`, whose ``KEY_lo`` / ``KEY_hi`` /
    ``KEY_std`` and ``seeds`` columns are carried along); the column groups in ``unranked`` get no marks."""
    if "row" not in summary:
        summary = summary.assign(row=summary["method"])
    keys = [c.key for c in spec.columns]
    long = summary.melt(id_vars=["row", "split", "run_id"], value_vars=keys, var_name="column", value_name="value")
    long["value"] = long["value"].astype(np.float64)
    for extra in ("lo", "hi", "std"):
        parts = [summary[f"{k}_{extra}"] if f"{k}_{extra}" in summary else pd.Series(np.nan, index=summary.index)
                 for k in keys]
        long[extra] = pd.concat(parts, ignore_index=True).astype(np.float64).to_numpy()
    long["seeds"] = np.tile(summary["seeds"].to_numpy() if "seeds" in summary else np.ones(len(summary), int),
                            len(keys))
    provenance = summary.get("gt_provenance", pd.Series("", index=summary.index)).astype(str)
    synthetic = frozenset(summary.loc[provenance.str.contains("synthetic"), "split"])
    unranked = set(unranked)
    ranks = np.full(len(long), np.nan)
    marks = np.full(len(long), "", dtype=object)
    for column in spec.columns:
        where = np.flatnonzero((long["column"] == column.key).to_numpy())
        for split, inner in long.iloc[where].groupby("split").indices.items():
            if split in unranked:
                continue
            index = where[inner]
            rank, mark = _marks(long["value"].iloc[index], column, column.shown_decimals(split in synthetic))
            ranks[index], marks[index] = rank.to_numpy(), mark.to_numpy()
    long["rank"] = ranks
    long["mark"] = marks
    return Table(spec, long, list(dict.fromkeys(summary["row"])), list(dict.fromkeys(summary["split"])),
                 synthetic)


def row_frame(runs: list[Run], thresholds: Thresholds, metrics: list[Metric] | None = None,
              options=None, intervals: dict | None = None) -> pd.DataFrame:
    """One row per (table row, column group): the :func:`summary_frame` numbers, averaged over a row's seeds
    (``KEY_std``: their standard deviation, ``seeds``: how many), with the intervals (``KEY_lo`` / ``KEY_hi``)
    where given. ``run_id`` joins the ids of a row's runs."""
    summary = summary_frame(runs, thresholds, metrics)
    keys = [k for k in summary.columns if k not in ("row", "method", "label", "split", "run_id", "gt_provenance",
                                                     "rr_thresholds")]
    grouped = summary.groupby(["row", "split"], sort=False)
    first = grouped[["method", "label", "gt_provenance", "rr_thresholds"]].first()
    out = first.assign(run_id=grouped["run_id"].agg(",".join), seeds=grouped.size())
    numbers = summary[["row", "split", *keys]].assign(**{k: summary[k].astype(np.float64) for k in keys})
    means = numbers.groupby(["row", "split"], sort=False)[keys].mean()
    stds = numbers.groupby(["row", "split"], sort=False)[keys].std(ddof=1).add_suffix("_std")
    out = pd.concat([out, means, stds], axis=1).reset_index()
    if intervals:
        for suffix, i in (("lo", 0), ("hi", 1)):
            for key in {k for (_, _, k) in intervals}:
                out[f"{key}_{suffix}"] = [intervals.get((r, g, key), (np.nan, np.nan))[i]
                                          for r, g in zip(out["row"], out["split"])]
    return out


def build_tables(runs: Iterable[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 published: list | None = None, options=None, compared: Comparison | None = None) -> list[Table]:
    """The report tables of the given runs: every metric's (paper accuracy, isotropic accuracy, recall, compute,
    then the 3DMatch recall and plugin metrics' tables where some run has a number for them); ``published``
    values (:func:`regbench.reports.published.published_values`) add rows where their split and convention
    match. ``options`` (:class:`~regbench.reports.paired.ReportOptions`) say on which pairs the rows are
    compared and how the intervals are made; the marks come from paired tests against each column's best."""
    from .paired import ReportOptions
    from .published import rows_for

    options = options or ReportOptions()
    compared = compared or comparison(runs, thresholds, options)
    metrics = active_metrics()
    summary = compared.frame(thresholds)
    tables = []
    for metric in metrics:
        for spec in metric.tables:
            # e.g. the indoor recall exists only for 3DMatch-style runs: an outdoor report prints no empty table
            if not (metric.always_reported or summary[[c.key for c in spec.columns]].notna().to_numpy().any()):
                continue
            table = build_table(summary, spec, compared.unranked)
            table = significance(table, compared, options)
            if spec.name == "recall":
                table = replace(table, reference=identity_floor(compared, thresholds, table))
            if published:
                rows = rows_for(spec.name, [c.key for c in spec.columns], table.splits, published, thresholds,
                                compared.protocol_ok)
                table = replace(table, published=tuple(rows))
            tables.append(table)
    return tables


@dataclass(frozen=True)
class Comparison:
    """What a report compares: the runs cut to their compared pairs, the rows as units, the pair counts, the
    intervals, the groups not ranked (rows over different pairs) and notes."""

    runs: list[Run]
    units: dict
    counts: list
    intervals: dict
    unranked: frozenset[str]
    notes: list[str]
    bootstrap: str
    protocol_ok: dict  # column group -> "" where a run of it follows its split's published protocol, else why not
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    def frame(self, thresholds: Thresholds) -> pd.DataFrame:
        """:func:`row_frame` of the compared runs with their intervals (computed once per thresholds)."""
        if thresholds not in self.cache:
            self.cache[thresholds] = row_frame(self.runs, thresholds, intervals=self.intervals)
        return self.cache[thresholds]


def comparison(runs: Iterable[Run], thresholds: Thresholds, options) -> Comparison:
    from .paired import intervals, restrict_to_common, units
    from .published import protocol_problems

    grouped = unique_runs(runs)
    restricted, counts, notes = restrict_to_common(grouped, options.pairs)
    rows = units(restricted, thresholds)
    unranked = set()
    for group in dict.fromkeys(r.split_group for r in restricted):
        keysets = {frozenset(np.concatenate(u.keys).tolist()) for u in rows.values() if u.group == group}
        if len(keysets) > 1:
            unranked.add(group)
            if options.pairs == "all":
                notes.append(f"`{group}`: with --pairs all its rows are over different pairs, so they are not ranked")
    spans = [k for u in rows.values() for k in u.keys]
    from .paired import bootstrap_kind

    kind = bootstrap_kind(spans)
    problems = {}
    for run in grouped:
        problems.setdefault(run.split_group, []).append(protocol_problems(run))
    protocol_ok = {g: "" if any(p == "" for p in ps) else ps[0] for g, ps in problems.items()}
    return Comparison(restricted, rows, counts, intervals(rows, options), frozenset(unranked), notes, kind,
                      protocol_ok)


def significance(table: Table, compared: Comparison, options) -> Table:
    """Mark every row not significantly worse than its column's best (``"tie"``), from paired tests against
    the best row, Holm-corrected over every test of the table; the table's footnotes say how."""
    from . import stats
    from .paired import TESTS, paired_test

    values = table.values
    tests, keys = [], []
    cache = {}
    too_few = []
    blocks: dict[tuple[str, str], list[tuple[int, dict]]] = {}
    for i, record in zip(values.index, values.to_dict("records")):
        blocks.setdefault((record["column"], record["split"]), []).append((i, record))
    for column in table.spec.columns:
        if column.better is None or column.key not in TESTS:
            continue
        for split in table.splits:
            block = blocks.get((column.key, split), [])
            if split in compared.unranked:
                continue
            best = [r["row"] for _, r in block if r["rank"] == 1]
            if not best or sum(not np.isnan(r["value"]) for _, r in block) < 2:
                continue
            best_row = best[0]
            for i, record in block:
                if record["rank"] == 1 or np.isnan(record["value"]):
                    continue
                quantity = TESTS[column.key]
                cache_key = (split, best_row, record["row"], quantity)
                if cache_key not in cache:
                    cache[cache_key] = paired_test(compared.units[(best_row, split)],
                                                   compared.units[(record["row"], split)], column.key)
                result = cache[cache_key]
                if not result.done:
                    too_few.append(f"`{split}` {record['row']} against {best_row}, {column.family} {column.stat}"
                                   .rstrip() + f": {result.note}")
                    continue
                tests.append(cache_key)
                keys.append(i)
    distinct = list(dict.fromkeys(tests))
    adjusted = dict(zip(distinct, stats.holm([cache[k].p for k in distinct]))) if distinct else {}
    marks = values["mark"].to_numpy(dtype=object).copy()
    p_adj = np.full(len(values), np.nan)
    position = {label: k for k, label in enumerate(values.index)}
    for i, cache_key in zip(keys, tests):
        p_adj[position[i]] = adjusted[cache_key]
        if adjusted[cache_key] >= options.alpha:
            marks[position[i]] = "tie"
    values = values.assign(mark=marks, p_holm=p_adj)
    notes = []
    if distinct or too_few:
        tested = {TESTS[k][1] for k in (c.key for c in table.spec.columns) if k in TESTS}
        how = " and ".join(part for test, part in (("wilcoxon", "Wilcoxon signed-rank tests on the per-pair errors"),
                                                   ("mcnemar", "exact McNemar tests on success")) if test in tested)
        notes.append(f"Bold: the best value of its column group, as printed; bold with {TIE_MARK}: not significantly "
                     f"worse than it ({how}, two-sided, paired on the pairs both rows have, Holm-corrected over the "
                     f"{len(distinct)} tests of this table, alpha = {options.alpha:g}); plain: significantly worse.")
    notes += too_few
    return replace(table, values=values, notes=tuple(notes))


def identity_floor(compared: Comparison, thresholds: Thresholds, table: Table) -> tuple:
    """The recall of the identity transform (no motion estimated) on each group's compared pairs: the floor a
    method must beat, shown where no row is the ``identity`` method."""
    from ..metrics.pose_error import pair_errors
    from .paired import success

    cells = {}
    for group in table.splits:
        members = [r for r in compared.runs if r.split_group == group]
        if not members or any(r.method == "identity" for r in members):
            continue
        first = members[0].row
        pairs = pd.concat([r.pairs for r in members if r.row == first], ignore_index=True)
        T_gt = np.tile(np.eye(4), (len(pairs), 1, 1))
        T_gt[:, :3, :4] = pairs[[f"gt_{k}" for k in range(12)]].to_numpy(np.float64).reshape(-1, 3, 4)
        errors = pair_errors(np.tile(np.eye(4), (len(pairs), 1, 1)), T_gt)
        frame = pd.DataFrame({"status": "ok", "rte_m": errors["rte_m"], "rre_deg": errors["rre_deg"]})
        cells[(group, "rr_pct")] = f"{100 * success(frame, thresholds).mean():.1f}"
    return (("identity (floor)", cells),) if cells else ()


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
