"""The numbers of the report tables: one tidy frame per table, built from a list of runs.

Every number comes from :func:`regbench.metrics.summarize` over a run's stored pairs; this module only
converts units (metres to cm, seconds to ms, fractions to %), lays the summaries out and ranks them.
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
from ..metrics import PAIR_COLUMNS, THRESHOLD_PRESETS, Thresholds, summarize
from ..store import pairs_provenance, read_run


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


@dataclass(frozen=True)
class Column:
    """One printed number of a table group: ``key`` in the summary frame, its header and how to rank it."""

    key: str
    family: str  # first header level inside a split group, with the unit: "RTE (cm)"
    stat: str  # second header level: "MAE"; "" when the family has a single number
    decimals: int
    better: str | None = None  # "lower", "higher", or None for numbers that are not ranked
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


TABLES: tuple[TableSpec, ...] = (
    TableSpec("paper", "Accuracy, paper convention (DCP / VCR-Net)",
              "RTE in cm, RRE in degrees; Euler 'zyx' per-axis differences, MAE / RMSE pooled over pairs x 3 axes, "
              "all pairs counted. Lower is better.",
              (Column("paper_rte_mae_cm", "RTE (cm)", "MAE", 2, "lower", 3),
               Column("paper_rte_rmse_cm", "RTE (cm)", "RMSE", 2, "lower", 3),
               Column("paper_rre_mae_deg", "RRE (deg)", "MAE", 2, "lower", 3),
               Column("paper_rre_rmse_deg", "RRE (deg)", "RMSE", 2, "lower", 3))),
    TableSpec("isotropic", "Accuracy, isotropic convention (GeoTransformer)",
              "RTE = length of the translation error in cm, RRE = geodesic rotation angle in degrees, all pairs "
              "counted. Lower is better.",
              (Column("iso_rte_mae_cm", "RTE (cm)", "MAE", 2, "lower", 3),
               Column("iso_rte_rmse_cm", "RTE (cm)", "RMSE", 2, "lower", 3),
               Column("iso_rte_median_cm", "RTE (cm)", "median", 2, "lower", 3),
               Column("iso_rre_mae_deg", "RRE (deg)", "MAE", 2, "lower", 3),
               Column("iso_rre_rmse_deg", "RRE (deg)", "RMSE", 2, "lower", 3),
               Column("iso_rre_median_deg", "RRE (deg)", "median", 2, "lower", 3))),
    TableSpec("recall", "Registration recall",
              "Success: {thresholds}. RR over all pairs (higher is better); TE / RE averaged over the successful "
              "pairs (lower is better).",
              (Column("rr_pct", "RR (%)", "", 1, "higher"),
               Column("te_cm", "TE (cm)", "", 2, "lower", 3),
               Column("re_deg", "RE (deg)", "", 2, "lower", 3))),
    TableSpec("compute", "Compute",
              "Per pair over the successful pairs, as the runner recorded them (see the device of each run above): "
              "the forward pass in seconds (the paper's figure: synchronised on GPU, data loading excluded), the "
              "method's own preprocessing (e.g. PosDiffNet's voxel pyramids) apart, each independent of pair "
              "order; peak memory in GB (GPU: peak allocated by torch; CPU: resident-set growth); parameters (M) "
              "and checkpoint size (MB) of learned methods. Not ranked.",
              (Column("time_mean_s", "Forward (s)", "mean", 3),
               Column("time_median_s", "Forward (s)", "median", 3),
               Column("prep_mean_s", "Prep (s)", "mean", 3),
               Column("mem_peak_gb", "Memory (GB)", "peak", 2),
               Column("params_m", "Params (M)", "", 2),
               Column("checkpoint_mb", "Checkpoint (MB)", "", 1),
               Column("pairs", "Pairs", "total", 0),
               Column("failed", "Pairs", "failed", 0))),
    TableSpec("indoor", "Registration recall, 3DMatch convention",
              "A pair is registered when xi^T Sigma xi / Sigma[0,0] < 0.2^2 (Sigma from gt.info, xi = (t, q_xyz) of "
              "inv(T_gt) T_est); pairs with j - i <= 1 are not counted; RR is averaged over scenes. Higher is better.",
              (Column("indoor_rr_pct", "RR (%)", "", 1, "higher"),)),
)

SUMMARY_KEYS: tuple[str, ...] = tuple(dict.fromkeys(c.key for spec in TABLES for c in spec.columns))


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
    synthetic: frozenset[str] = frozenset()  # splits whose ground truth is synthetic (printed with more decimals)

    def decimals(self, column: Column, split: str) -> int:
        return column.shown_decimals(split in self.synthetic)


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


def _column(pairs: pd.DataFrame, name: str) -> np.ndarray:
    return pd.to_numeric(pairs[name], errors="coerce").to_numpy(dtype=np.float64)


def run_summary(run: Run, thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"]) -> dict[str, Any]:
    """One run's printed numbers, in report units, keyed as :data:`SUMMARY_KEYS` (plus its identity)."""
    pairs = run.pairs
    errors = {name: _column(pairs, name) for name in PAIR_COLUMNS}
    ok = (pairs["status"] == "ok").to_numpy()
    s = summarize(errors, ok, _column(pairs, "time_s"), _column(pairs, "mem_mb"), thresholds)
    paper, iso, recall = s["paper"], s["isotropic"], s["recall"]
    return {
        "method": run.method, "split": run.split, "run_id": run.run_id,
        "gt_provenance": run.gt_provenance,
        "paper_rte_mae_cm": 100 * paper["rte_mae_m"], "paper_rte_rmse_cm": 100 * paper["rte_rmse_m"],
        "paper_rre_mae_deg": paper["rre_mae_deg"], "paper_rre_rmse_deg": paper["rre_rmse_deg"],
        "iso_rte_mae_cm": 100 * iso["rte_mae_m"], "iso_rte_rmse_cm": 100 * iso["rte_rmse_m"],
        "iso_rte_median_cm": 100 * iso["rte_median_m"], "iso_rre_mae_deg": iso["rre_mae_deg"],
        "iso_rre_rmse_deg": iso["rre_rmse_deg"], "iso_rre_median_deg": iso["rre_median_deg"],
        "rr_pct": 100 * recall["rr"], "te_cm": 100 * recall["te_m"], "re_deg": recall["re_deg"],
        "rr_thresholds": thresholds.label(),
        "time_mean_s": s["time"]["mean_s"], "time_median_s": s["time"]["median_s"],
        "mem_peak_gb": s["memory"]["peak_mb"] / 1024, **_method_facts(pairs, ok),
        "pairs": s["pairs"], "failed": s["failed"],
        "indoor_rr_pct": _indoor_rr_pct(run),
    }


def _method_facts(pairs: pd.DataFrame, ok: np.ndarray) -> dict[str, float]:
    """Mean preprocessing time (``info.prep_s``) over the successful pairs, and the model facts a learned
    method reports with every pair (``info.parameters``, ``info.checkpoint_mb``); NaN where absent."""
    import json

    infos = [json.loads(text) if isinstance(text, str) and text else {}
             for text in (pairs["info"] if "info" in pairs else [])]
    infos = [info for info, good in zip(infos, ok) if good] if len(infos) == len(ok) else []

    def mean(key: str, scale: float = 1.0) -> float:
        values = [float(i[key]) for i in infos if isinstance(i.get(key), (int, float))]
        return scale * float(np.mean(values)) if values else float("nan")

    return {"prep_mean_s": mean("prep_s"), "params_m": mean("parameters", 1e-6), "checkpoint_mb": mean("checkpoint_mb")}


def _indoor_rr_pct(run: Run) -> float:
    from ..metrics_indoor import summarize_stored

    if "indoor_err_m2" not in run.pairs:
        return float("nan")
    indoor = summarize_stored(list(run.pairs["pair_id"]), _column(run.pairs, "indoor_err_m2"),
                              (run.pairs["status"] != "ok").to_numpy())
    return float("nan") if indoor is None else 100 * indoor["rr"]


def summary_frame(runs: Iterable[Run], thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"]) -> pd.DataFrame:
    """One row per (method, split): identity, ground-truth provenance and every printed number, in report units."""
    rows = [run_summary(run, thresholds) for run in unique_runs(runs)]
    return pd.DataFrame(rows, columns=["method", "split", "run_id", "gt_provenance", *SUMMARY_KEYS, "rr_thresholds"])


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
    long = summary.melt(id_vars=["method", "split", "run_id"], value_vars=[c.key for c in spec.columns],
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
    return Table(spec, long, list(dict.fromkeys(summary["method"])), list(dict.fromkeys(summary["split"])),
                 synthetic)


def build_tables(runs: Iterable[Run], thresholds: Thresholds = THRESHOLD_PRESETS["geotransformer"]) -> list[Table]:
    """The four report tables (paper accuracy, isotropic accuracy, recall, compute) of the given runs."""
    summary = summary_frame(runs, thresholds)
    # The indoor recall exists only for 3DMatch-style runs: an outdoor report does not print an empty table.
    return [build_table(summary, spec) for spec in TABLES
            if spec.name != "indoor" or summary["indoor_rr_pct"].notna().any()]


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
