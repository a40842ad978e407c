"""The metric contract: what a metric stores per pair, how it scores a pair, summarises a run and lays out its
report table. The built-in metrics (paper convention, isotropic, recall, compute in :mod:`regbench.metrics.builtin`; the
3DMatch covariance recall in :mod:`regbench.metrics.indoor`) implement it like any plugin: the entry-point group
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

from .pose_error import DEFAULT_THRESHOLDS, PAIR_COLUMNS, THRESHOLD_PRESETS, Thresholds, summarize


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
#: The built-in metrics' per-pair columns, in the order every run folder's store has had them (the store creates
#: them with the table; a plugin metric's are added later). indoor_err_m2: the 3DMatch covariance error
#: (:mod:`regbench.metrics.indoor`), NULL for pairs without a gt.info covariance.
BASE_COLUMNS = PAIR_ERROR_COLUMNS + ("time_s", "mem_mb", "indoor_err_m2")
#: The metric columns ``pairs.csv`` shows first, after the pair id and the transforms.
LEADING_COLUMNS = ("rte_m", "rre_deg", "time_s")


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
            value = metric.summarize(run, DEFAULT_THRESHOLDS)
            if value is not None:
                out[metric.name] = value
    return out
