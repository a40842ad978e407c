"""The built-in metrics: accuracy in the paper's convention and the isotropic one, registration recall, and
compute. Each is a plain :class:`~regbench.metrics.contract.Metric` subclass, declared in
:data:`regbench.metrics.BUILTINS` as a plugin package would declare it."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .contract import ISOTROPIC_COLUMNS, PAPER_COLUMNS, Column, Metric, RunColumns, ScoredPair, TableSpec
from .pose_error import Thresholds, pair_errors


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


class _Accuracy(_Section):
    """An accuracy metric (paper or isotropic convention): its per-pair error columns, and a table of RTE (cm) and
    RRE (deg) statistics read from its summary section (metres and degrees). A subclass names its ``prefix``,
    ``stats``, ``title`` and ``note``; the table and its units follow from them."""

    prefix: ClassVar[str] = ""
    stats: ClassVar[tuple[str, ...]] = ()
    title: ClassVar[str] = ""
    note: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        table, units = [], {}
        # the paper's precision: two decimals, three in its synthetic tables
        for error, family, unit, source_unit, scale in (("rte", "RTE (cm)", "cm", "m", 100),
                                                          ("rre", "RRE (deg)", "deg", "deg", 1)):
            for stat in cls.stats:
                key = f"{cls.prefix}_{error}_{stat}_{unit}"
                table.append(Column(key, family, _STAT_LABELS[stat], 2, "lower", 3))
                units[key] = (f"{error}_{stat}_{source_unit}", scale)
        cls.section, cls.units = cls.name, units
        cls.tables = (TableSpec(cls.name, cls.title, cls.note, tuple(table)),)


class Paper(_Accuracy):
    """per-axis Euler 'zyx' / translation differences, MAE and RMSE pooled over pairs x 3 axes"""

    name, prefix, stats, columns = "paper", "paper", ("mae", "rmse"), PAPER_COLUMNS
    description = "per-axis Euler 'zyx' / translation differences, MAE and RMSE pooled over pairs x 3 axes"
    title = "Accuracy, paper convention (DCP / VCR-Net)"
    note = ("RTE in cm, RRE in degrees; Euler 'zyx' per-axis differences, MAE / RMSE pooled over pairs x 3 axes, all "
            "pairs counted. Lower is better.")


class Isotropic(_Accuracy):
    """RTE = |t error| (m), RRE = geodesic angle (deg); MAE, RMSE, median over all pairs"""

    name, prefix, stats, columns = "isotropic", "iso", ("mae", "rmse", "median"), ISOTROPIC_COLUMNS
    description = "RTE = |t error| (m), RRE = geodesic angle (deg); MAE, RMSE, median over all pairs"
    title = "Accuracy, isotropic convention (GeoTransformer)"
    note = ("RTE = length of the translation error in cm, RRE = geodesic rotation angle in degrees, all pairs "
            "counted. Lower is better.")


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
