"""The metric contract: what a metric stores per pair, how it scores a pair, summarises a run and lays out its
report table. The built-in metrics (paper convention, isotropic, recall, compute; the 3DMatch covariance recall
in :mod:`regbench.metrics.indoor`) are registered through it like any plugin: the entry-point group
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

from .pose_error import PAIR_COLUMNS, THRESHOLD_PRESETS, Thresholds, pair_errors, summarize


@dataclass(frozen=True)
class Column:
    """One printed number of a table group: ``key`` in the summary frame, its header and how to rank it."""

    key: str
    family: str  # first header level inside a split group, with the unit: "RTE (cm)"
    stat: str  # second header level: "MAE"; "" when the family has a single number
    decimals: int
    better: Literal["lower", "higher"] | None = None  # None for numbers that are not ranked
    synthetic_decimals: int | None = None  # on splits with synthetic ground truth (the paper's SE(3) tables)

    def shown_decimals(self, synthetic: bool) -> int:
        """The paper's precision: RTE / RRE with two decimals, three in the synthetic tables."""
        return self.synthetic_decimals if synthetic and self.synthetic_decimals is not None else self.decimals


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
    prep_s: float = float("nan")  # the method's own preprocessing (Method.prepare), NaN for methods without
    facts: dict | None = None  # a learned method's model facts (Method.model_facts): parameters, checkpoint_mb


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
        """:func:`regbench.metrics.pose_error.summarize` of these pairs (the built-in metrics' numbers), computed once."""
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
    #: It needs what only a run has: the pair's scans or split entry (``ScoredPair.spec`` / ``dataset``), or the
    #: method's own measurements; ``regbench rescore``, which scores the stored transforms, refuses it.
    needs_data: ClassVar[bool] = False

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
    """A built-in metric whose summary is one section of :func:`regbench.metrics.pose_error.summarize` (``section``) and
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
    # the paper's precision: two decimals, three in its synthetic tables
    for error, family, unit, source_unit, scale in (("rte", "RTE (cm)", "cm", "m", 100),
                                                      ("rre", "RRE (deg)", "deg", "deg", 1)):
        for stat in stats:
            key = f"{prefix}_{error}_{stat}_{unit}"
            table.append(Column(key, family, _STAT_LABELS[stat], 2, "lower", 3))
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
                         Column("te_cm", "TE (cm)", "", 2, "lower", 3),
                         Column("re_deg", "RE (deg)", "", 2, "lower", 3))),)
    units = {"rr_pct": ("rr", 100), "te_cm": ("te_m", 100), "re_deg": ("re_deg", 1)}


class Compute(Metric):
    name = "compute"
    description = ("the forward pass's wall time and peak memory, the method's own preprocessing apart, and a "
                   "learned method's size, over the successful pairs")
    columns = ("time_s", "mem_mb", "prep_s", "parameters", "checkpoint_mb")
    per_preset = always_reported = True
    needs_data = True  # measured while the method ran
    tables = (TableSpec("compute", "Compute",
                        "Per pair over the successful pairs, as the runner recorded them (see the device of each run "
                        "above): the forward pass in seconds (the paper's figure: synchronised on GPU, data loading "
                        "excluded), the method's own preprocessing (e.g. PosDiffNet's voxel pyramids) apart, each "
                        "independent of pair order; peak memory in GB (GPU: peak allocated by torch; CPU: "
                        "resident-set growth); parameters (M) and checkpoint size (MB) of learned methods. Not "
                        "ranked.",
                        (Column("time_mean_s", "Forward (s)", "mean", 3),
                         Column("time_median_s", "Forward (s)", "median", 3),
                         Column("prep_mean_s", "Prep (s)", "mean", 3),
                         Column("mem_peak_gb", "Memory (GB)", "peak", 2),
                         Column("params_m", "Params (M)", "", 2),
                         Column("checkpoint_mb", "Checkpoint (MB)", "", 1),
                         Column("pairs", "Pairs", "total", 0),
                         Column("failed", "Pairs", "failed", 0))),)

    def score(self, pair: ScoredPair) -> dict[str, float | None]:
        facts = pair.facts or {}
        return {"time_s": pair.time_s, "mem_mb": pair.mem_mb, "prep_s": pair.prep_s,
                "parameters": facts.get("parameters"), "checkpoint_mb": facts.get("checkpoint_mb")}

    def summarize(self, run: RunColumns, thresholds: Thresholds) -> dict[str, Any]:
        s = run.summary(thresholds)
        return {"time": s["time"], "memory": s["memory"]}

    def report(self, run: RunColumns, thresholds: Thresholds) -> dict[str, float]:
        s = run.summary(thresholds)

        def mean(name: str, scale: float = 1.0) -> float:
            values = run.column(name)[run.ok]
            values = values[np.isfinite(values)]
            return scale * float(values.mean()) if values.size else float("nan")

        return {"time_mean_s": s["time"]["mean_s"], "time_median_s": s["time"]["median_s"],
                "prep_mean_s": mean("prep_s"), "mem_peak_gb": s["memory"]["peak_mb"] / 1024,
                "params_m": mean("parameters", 1e-6), "checkpoint_mb": mean("checkpoint_mb"),
                "pairs": s["pairs"], "failed": s["failed"]}


def active_metrics() -> list[Metric]:
    """One instance of every registered metric: the built-ins in their report order, then entry points and
    plugin files in the order they were registered."""
    from ..registry import metrics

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
