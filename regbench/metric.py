"""The metric contract: what a metric stores per pair, how it scores a pair, summarises a run and lays out its
report table. The built-in metrics (paper convention, isotropic, recall, compute; the 3DMatch covariance recall
in :mod:`regbench.metrics_indoor`) are registered through it like any plugin: the entry-point group
``regbench.metrics`` or a ``--plugin FILE.py`` that defines a :class:`Metric` subclass with a ``name``.

A metric's ``columns`` become REAL columns of the store and of ``pairs.csv`` (the store adds them to older run
folders as NULL); :meth:`Metric.score` fills them in the worker for every pair (failed pairs are scored at their
initial guess); :meth:`Metric.summarize` gives the metric's part of ``summary.json``; :meth:`Metric.report`
gives the numbers of its ``tables`` in report units (keyed by the tables' column keys).

This module imports numpy only: the run path and ``regbench --help`` stay light.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from .metrics import PAIR_COLUMNS, THRESHOLD_PRESETS, Thresholds, pair_errors, summarize


@dataclass(frozen=True)
class Column:
    """One printed number of a table group: ``key`` in the summary frame, its header and how to rank it."""

    key: str
    family: str  # first header level inside a split group, with the unit: "RTE (cm)"
    stat: str  # second header level: "MAE"; "" when the family has a single number
    decimals: int
    better: Literal["lower", "higher"] | None = None  # None for numbers that are not ranked


@dataclass(frozen=True)
class TableSpec:
    """A table: rows are methods, column groups are splits, each group holds ``columns``."""

    name: str
    title: str
    note: str  # may name ``{thresholds}``
    columns: tuple[Column, ...]


@dataclass(frozen=True)
class ScoredPair:
    """What a metric may look at to score one pair. Transforms are 4x4 and map the source into the target;
    ``T_est`` is the estimate composed with the initial guess (the initial guess itself for a failed pair).
    ``dataset`` and ``spec`` are None for a pair whose worker died (scored in the parent process)."""

    pair_id: str
    T_est: np.ndarray
    T_gt: np.ndarray
    T_init: np.ndarray
    ok: bool
    time_s: float = float("nan")
    mem_mb: float = float("nan")
    spec: Any = None
    dataset: Any = None


@dataclass
class RunColumns:
    """A run's stored pairs, column by column (from the store in the runner, from a DataFrame in reports)."""

    pair_ids: list[str]
    ok: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """A REAL column as float64, NULL as NaN (all NaN when the run predates the column)."""
        if name not in self.values:
            return np.full(len(self.pair_ids), np.nan)
        return self.values[name]

    def errors(self) -> dict[str, np.ndarray]:
        return {name: self.column(name) for name in PAIR_ERROR_COLUMNS}

    def summary(self, thresholds: Thresholds) -> dict[str, Any]:
        """:func:`regbench.metrics.summarize` of these pairs (the built-in metrics' numbers), computed once."""
        key = (thresholds.rot_deg, thresholds.trans_m, thresholds.name)
        cache = self.__dict__.setdefault("_summaries", {})
        if key not in cache:
            cache[key] = summarize(self.errors(), self.ok, self.column("time_s"), self.column("mem_mb"), thresholds)
        return cache[key]


PAIR_ERROR_COLUMNS = PAIR_COLUMNS
ISOTROPIC_COLUMNS = PAIR_COLUMNS[:2]  # rre_deg, rte_m
PAPER_COLUMNS = PAIR_COLUMNS[2:]  # dr_0_deg .. dt_z_m


class Metric:
    """A metric plugin. Subclasses set ``name`` and implement what they need of the four parts.

    ``per_preset``: its summary lives inside each recall-threshold preset of ``summary.json`` (``metrics.
    geotransformer.<key>``) rather than at ``metrics.<name>``. ``always_reported``: its tables are printed even
    when no run has a value (the built-ins); a plugin's table appears only where some run has a number.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    columns: ClassVar[tuple[str, ...]] = ()
    tables: ClassVar[tuple[TableSpec, ...]] = ()
    per_preset: ClassVar[bool] = False
    always_reported: ClassVar[bool] = False

    def score(self, pair: ScoredPair) -> dict[str, float | None]:
        """Values of :attr:`columns` for one pair (None is stored as NULL)."""
        return {}

    def summarize(self, run: RunColumns, thresholds: Thresholds) -> dict[str, Any] | None:
        """This metric's part of ``summary.json``, or None to leave it out (nothing to say about this run)."""
        return None

    def report(self, run: RunColumns, thresholds: Thresholds) -> dict[str, float]:
        """The numbers of :attr:`tables` for one run, in report units, keyed by column key (NaN: no value)."""
        return {}


class _Section(Metric):
    """A built-in metric whose summary is one section of :func:`regbench.metrics.summarize` (``section``) and
    whose report numbers are that section's values in report units: ``units`` maps a table column key to
    (the section's key, scale)."""

    section: ClassVar[str] = ""
    units: ClassVar[dict[str, tuple[str, float]]] = {}
    per_preset = always_reported = True

    def score(self, pair: ScoredPair) -> dict[str, float | None]:
        if not self.columns:
            return {}
        errors = pair_errors(pair.T_est, pair.T_gt)
        return {k: float(errors[k]) for k in self.columns}

    def summarize(self, run: RunColumns, thresholds: Thresholds) -> dict[str, Any]:
        return {self.section: run.summary(thresholds)[self.section]}

    def report(self, run: RunColumns, thresholds: Thresholds) -> dict[str, float]:
        part = run.summary(thresholds)[self.section]
        return {key: scale * part[source] for key, (source, scale) in self.units.items()}


_STAT_LABELS = {"mae": "MAE", "rmse": "RMSE", "median": "median"}


def _accuracy(name: str, prefix: str, stats: tuple[str, ...], columns: tuple[str, ...], description: str,
              title: str, note: str) -> type[_Section]:
    """An accuracy metric (paper or isotropic convention): its per-pair error columns, and a table of RTE (cm)
    and RRE (deg) statistics read from its summary section (metres and degrees)."""
    table, units = [], {}
    for error, family, unit, source_unit, scale, decimals in (("rte", "RTE (cm)", "cm", "m", 100, 2),
                                                                ("rre", "RRE (deg)", "deg", "deg", 1, 3)):
        for stat in stats:
            key = f"{prefix}_{error}_{stat}_{unit}"
            table.append(Column(key, family, _STAT_LABELS[stat], decimals, "lower"))
            units[key] = (f"{error}_{stat}_{source_unit}", scale)
    return type(name.capitalize(), (_Section,), {
        "__module__": __name__, "__doc__": description, "name": name, "section": name, "description": description,
        "columns": columns, "units": units, "tables": (TableSpec(name, title, note, tuple(table)),)})


Paper = _accuracy("paper", "paper", ("mae", "rmse"), PAPER_COLUMNS,
                  "per-axis Euler 'zyx' / translation differences, MAE and RMSE pooled over pairs x 3 axes",
                  "Accuracy, paper convention (DCP / VCR-Net)",
                  "RTE in cm, RRE in degrees; Euler 'zyx' per-axis differences, MAE / RMSE pooled over pairs x 3 "
                  "axes, all pairs counted. Lower is better.")
Isotropic = _accuracy("isotropic", "iso", ("mae", "rmse", "median"), ISOTROPIC_COLUMNS,
                      "RTE = |t error| (m), RRE = geodesic angle (deg); MAE, RMSE, median over all pairs",
                      "Accuracy, isotropic convention (GeoTransformer)",
                      "RTE = length of the translation error in cm, RRE = geodesic rotation angle in degrees, all "
                      "pairs counted. Lower is better.")


class Recall(_Section):
    name = section = "recall"
    description = "registration recall: RRE and RTE under the preset's thresholds; TE / RE of the successes"
    tables = (TableSpec("recall", "Registration recall",
                        "Success: {thresholds}. RR over all pairs (higher is better); TE / RE averaged over the "
                        "successful pairs (lower is better).",
                        (Column("rr_pct", "RR (%)", "", 1, "higher"),
                         Column("te_cm", "TE (cm)", "", 2, "lower"),
                         Column("re_deg", "RE (deg)", "", 3, "lower"))),)
    units = {"rr_pct": ("rr", 100), "te_cm": ("te_m", 100), "re_deg": ("re_deg", 1)}


class Compute(Metric):
    name = "compute"
    description = "wall time and peak memory of the registration call, over the successful pairs"
    columns = ("time_s", "mem_mb")
    per_preset = always_reported = True
    tables = (TableSpec("compute", "Compute",
                        "Wall time and peak memory per pair over the successful pairs, as the runner recorded them "
                        "(see the device of each run above). Not ranked.",
                        (Column("time_mean_ms", "Time (ms)", "mean", 1),
                         Column("time_median_ms", "Time (ms)", "median", 1),
                         Column("mem_peak_mb", "Memory (MB)", "peak", 1),
                         Column("pairs", "Pairs", "total", 0),
                         Column("failed", "Pairs", "failed", 0))),)

    def score(self, pair: ScoredPair) -> dict[str, float | None]:
        return {"time_s": pair.time_s, "mem_mb": pair.mem_mb}

    def summarize(self, run: RunColumns, thresholds: Thresholds) -> dict[str, Any]:
        s = run.summary(thresholds)
        return {"time": s["time"], "memory": s["memory"]}

    def report(self, run: RunColumns, thresholds: Thresholds) -> dict[str, float]:
        s = run.summary(thresholds)
        return {"time_mean_ms": 1000 * s["time"]["mean_s"], "time_median_ms": 1000 * s["time"]["median_s"],
                "mem_peak_mb": s["memory"]["peak_mb"], "pairs": s["pairs"], "failed": s["failed"]}


def active_metrics() -> list[Metric]:
    """One instance of every registered metric: the built-ins in their report order, then entry points and
    plugin files in the order they were registered."""
    from .registry import metrics

    return [metrics.get(name)() for name in metrics.ordered_names()]


def score_pair(pair: ScoredPair, metrics: list[Metric] | None = None) -> dict[str, float | None]:
    """Every metric's columns for one pair."""
    out: dict[str, float | None] = {}
    for metric in active_metrics() if metrics is None else metrics:
        values = metric.score(pair)
        out.update({k: values.get(k) for k in metric.columns})
    return out


def summarize_run(run: RunColumns, metrics: list[Metric] | None = None) -> dict[str, Any]:
    """``summary.json``'s ``metrics``: each recall preset with the per-preset metrics' parts, then the others."""
    metrics = active_metrics() if metrics is None else metrics
    out: dict[str, Any] = {}
    for preset, thresholds in THRESHOLD_PRESETS.items():
        s = run.summary(thresholds)
        part: dict[str, Any] = {"pairs": s["pairs"], "failed": s["failed"]}
        for metric in metrics:
            if metric.per_preset:
                part.update(metric.summarize(run, thresholds) or {})
        out[preset] = part
    for metric in metrics:
        if not metric.per_preset:
            value = metric.summarize(run, THRESHOLD_PRESETS["geotransformer"])
            if value is not None:
                out[metric.name] = value
    return out
