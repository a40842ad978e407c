"""Robustness curves, error against pair distance, and per-sequence breakdowns: tables and figures.

- A **robustness series** is a set of runs whose splits differ in one numeric parameter of one perturbation
  (``gaussian.sigma`` 0.25, 0.5, 1.0, ...) and in nothing else, with the split that lacks the perturbation (the
  clean split) as the first point, at 0. Each row label is one line; RR, median RTE and median RRE are plotted
  against the parameter.
- A **distance breakdown** bins the pairs of a split whose protocol pairs frames by distance (``kitti-10m``) by
  the length of their ground-truth translation and gives the same three numbers per bin.
- A **sequence breakdown** gives them per sequence where a split's pairs span several.

Every number is the metrics' own over the run's stored pairs (or a subset of them): :func:`curve_numbers`, equal to
:func:`regbench.reports.tables.run_summary`'s (tested).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..metrics.pose_error import DEFAULT_THRESHOLDS, Thresholds
from .tables import Run, unique_runs
from .variants import differing_keys, flat_split_parameters

# (summary key, axis label): the numbers of every curve and breakdown
CURVE_NUMBERS = (("rr_pct", "RR (%)"), ("iso_rte_median_cm", "median RTE (cm)"),
                 ("iso_rre_median_deg", "median RRE (deg)"))
DISTANCE_BINS = 6


@dataclass(frozen=True)
class Series:
    """Runs that differ in one perturbation parameter: ``points`` are (x, run), the clean runs at x = 0 first."""

    parameter: str  # flat key, e.g. "gaussian.sigma"
    base: str  # the column group of the clean split, or the split name of the first run
    clean: frozenset[str]  # run ids of the clean runs
    points: tuple[tuple[float, Run], ...]

    @property
    def has_clean(self) -> bool:
        return bool(self.clean)

    @property
    def title(self) -> str:
        return f"Robustness to {self.parameter} on {self.base}"


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value)


def robustness_series(runs: Iterable[Run]) -> list[Series]:
    """Every robustness series among ``runs`` (at least two distinct parameter values, the clean split counting
    as 0), in order of first appearance."""
    runs = unique_runs(runs)
    flats = {r.run_id: flat_split_parameters(r.meta.get("split_config")) for r in runs
             if r.meta.get("split_config") is not None}
    known = [r for r in runs if r.run_id in flats]
    prefixes = list(dict.fromkeys(k for f in flats.values() for k, v in f.items() if "." not in k and v is True))
    out = []
    for prefix in prefixes:
        def rest(run: Run) -> tuple:
            items = [(k, v) for k, v in flats[run.run_id].items()
                     if k != prefix and not k.startswith(prefix + ".")]  # noqa: B023 - used in this iteration
            return tuple(sorted(items, key=lambda kv: kv[0]))

        groups: dict[tuple, list[Run]] = {}
        for run in known:
            if prefix in flats[run.run_id]:
                groups.setdefault(rest(run), []).append(run)
        for base_key, members in groups.items():
            clean = [r for r in known if prefix not in flats[r.run_id] and rest(r) == base_key]
            own = [{k: v for k, v in flats[r.run_id].items() if k.startswith(prefix + ".")} for r in members]
            numeric = [k for k in own[0] if all(_number(p.get(k)) for p in own)]
            single_setting = not differing_keys(own)
            for parameter in numeric:
                # runs that agree on every other parameter of the perturbation form one curve of this one
                curves: dict[str, list[int]] = {}
                for i, p in enumerate(own):
                    curves.setdefault(repr(sorted((k, v) for k, v in p.items() if k != parameter)), []).append(i)
                for indices in curves.values():
                    xs = {float(own[i][parameter]) for i in indices}
                    # one setting against the clean split: a curve of the perturbation's first parameter only
                    if len(xs) < 2 and not (clean and single_setting and parameter == numeric[0]):
                        continue
                    points = [(0.0, r) for r in clean]
                    points += sorted(((float(own[i][parameter]), members[i]) for i in indices), key=lambda xr: xr[0])
                    base = clean[0].split_group if clean else members[indices[0]].split
                    out.append(Series(parameter, base, frozenset(r.run_id for r in clean), tuple(points)))
    return out


def robustness_frame(series: Series, thresholds: Thresholds = DEFAULT_THRESHOLDS) -> pd.DataFrame:
    """One row per (row label, x): ``row, x, clean, run_id, split`` and the numbers of :data:`CURVE_NUMBERS`."""
    rows = []
    for x, run in series.points:
        summary = curve_numbers(run.pairs, thresholds)
        rows.append({"row": run.row, "x": x, "clean": run.run_id in series.clean, "run_id": run.run_id,
                     "split": run.split_group, **summary})
    frame = pd.DataFrame(rows)
    order = {row: i for i, row in enumerate(dict.fromkeys(frame["row"]))}
    return frame.sort_values(["row", "x"], key=lambda c: c.map(order) if c.name == "row" else c,
                             kind="stable").reset_index(drop=True)


def curve_numbers(pairs: pd.DataFrame, thresholds: Thresholds, mask: np.ndarray | None = None,
                  errors: tuple | None = None) -> dict:
    """``pairs`` and the numbers of :data:`CURVE_NUMBERS` of some pairs, as the metrics define them (RR over
    all pairs, failed ones never a success; medians over all pairs, failures at their initial guess), straight
    from the error columns (equal to :func:`~regbench.reports.tables.run_summary`'s: tested); ``errors``: the
    frame's :func:`_errors`, where the caller has them."""
    rte, rre, ok = errors or _errors(pairs, thresholds)
    if mask is not None:
        rte, rre, ok = rte[mask], rre[mask], ok[mask]
    n = rte.size
    nan = float("nan")
    return {"pairs": n, "rr_pct": 100.0 * ok.mean() if n else nan,
            "iso_rte_median_cm": 100.0 * float(np.median(rte)) if n else nan,
            "iso_rre_median_deg": float(np.median(rre)) if n else nan}


def _errors(pairs: pd.DataFrame, thresholds: Thresholds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(RTE, RRE, success) of every pair."""
    from .paired import success

    return pairs["rte_m"].to_numpy(np.float64), pairs["rre_deg"].to_numpy(np.float64), success(pairs, thresholds)


def _subset_rows(run: Run, masks: Iterable[tuple[object, np.ndarray]], thresholds: Thresholds) -> list[dict]:
    errors = _errors(run.pairs, thresholds)  # read once: a run's sequences and distance bins are subsets of it
    rows = []
    for key, mask in masks:
        if not mask.any():
            continue
        rows.append({"row": run.row, "key": key, **curve_numbers(run.pairs, thresholds, mask, errors)})
    return rows


def gt_distance_m(pairs: pd.DataFrame) -> np.ndarray:
    """Length of each pair's ground-truth translation (metres): how far apart the two scans were taken."""
    t = pairs[["gt_3", "gt_7", "gt_11"]].to_numpy(dtype=np.float64)
    return np.linalg.norm(t, axis=1)


def distance_groups(runs: list[Run]) -> dict[str, list[Run]]:
    """Column group -> runs, for the groups whose split pairs frames by distance (the 10 m protocol)."""
    out: dict[str, list[Run]] = {}
    for run in runs:
        config = run.meta.get("split_config") or {}
        if (config.get("protocol") or {}).get("name") == "distance":
            out.setdefault(run.split_group, []).append(run)
    return out


def distance_frame(runs: list[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS,
                   bins: int = DISTANCE_BINS) -> pd.DataFrame:
    """Runs of one column group, binned by ground-truth distance with edges at the quantiles of all their pairs:
    ``row, lo_m, hi_m, pairs`` and :data:`CURVE_NUMBERS` per (row, bin)."""
    distances = {run.run_id: gt_distance_m(run.pairs) for run in runs}
    every = np.concatenate(list(distances.values()))
    every = every[np.isfinite(every)]
    if every.size == 0:
        return pd.DataFrame(columns=["row", "lo_m", "hi_m", "pairs", *(k for k, _ in CURVE_NUMBERS)])
    edges = np.unique(np.quantile(every, np.linspace(0, 1, bins + 1)))
    if edges.size == 1:
        edges = np.array([edges[0], edges[0]])
    rows = []
    for run in runs:
        d = distances[run.run_id]
        index = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, edges.size - 2)
        masks = (((float(edges[b]), float(edges[b + 1])), np.isfinite(d) & (index == b)) for b in range(edges.size - 1))
        rows += _subset_rows(run, masks, thresholds)
    frame = pd.DataFrame(rows)
    frame[["lo_m", "hi_m"]] = pd.DataFrame(frame.pop("key").tolist(), index=frame.index)
    return frame[["row", "lo_m", "hi_m", "pairs", *(k for k, _ in CURVE_NUMBERS)]]


def sequences(pairs: pd.DataFrame) -> np.ndarray:
    """The sequence of each pair: the part of its id before ``/`` (ids are ``SEQ/TARGET-SOURCE``), "" for ids
    without one."""
    return np.array([i.rsplit("/", 1)[0] if "/" in i else "" for i in map(str, pairs["pair_id"])], dtype=object)


def sequence_frame(runs: list[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS) -> pd.DataFrame:
    """Per (row, sequence) numbers of one column group; empty when its pairs come from a single sequence."""
    seqs = {run.run_id: sequences(run.pairs) for run in runs}
    names = list(dict.fromkeys(s for values in seqs.values() for s in values))
    if len(names) < 2:
        return pd.DataFrame()
    rows = []
    for run in runs:
        rows += _subset_rows(run, ((name, seqs[run.run_id] == name) for name in names), thresholds)
    return pd.DataFrame(rows).rename(columns={"key": "sequence"})


def by_group(runs: Iterable[Run]) -> dict[str, list[Run]]:
    out: dict[str, list[Run]] = {}
    for run in unique_runs(runs):
        out.setdefault(run.split_group, []).append(run)
    return out


# --- figures --------------------------------------------------------------------------------------------------

def _three_panels(title: str):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 3.6))  # fixed margins: a constrained layout doubles the drawing time
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.16, top=0.86, wspace=0.28)
    fig.suptitle(title)
    return fig, axes


def robustness_figure(series: Series, frame: pd.DataFrame, colours: dict[str, str] | None = None):
    """RR, median RTE and median RRE against the parameter, one line per row label (``n`` pairs in the legend)."""
    fig, axes = _three_panels(series.title)
    for ax, (key, label) in zip(axes, CURVE_NUMBERS):
        for row, points in frame.groupby("row", sort=False):
            ax.plot(points["x"], points[key], marker="o", label=_legend(row, points), color=(colours or {}).get(row))
        ax.set_xlabel(series.parameter + (" (0 = clean split)" if series.has_clean else ""))
        _error_axis(ax, key, label, frame[key])
    axes[0].legend(fontsize="small")
    return fig


def distance_figure(group: str, frame: pd.DataFrame, colours: dict[str, str] | None = None):
    """The three numbers against the middle of each distance bin, one line per row label."""
    fig, axes = _three_panels(f"Error against pair distance, split {group}")
    for ax, (key, label) in zip(axes, CURVE_NUMBERS):
        for row, points in frame.groupby("row", sort=False):
            ax.plot((points["lo_m"] + points["hi_m"]) / 2, points[key], marker="o", label=_legend(row, points),
                    color=(colours or {}).get(row))
        ax.set_xlabel("distance between the scans (m)")
        _error_axis(ax, key, label, frame[key])
    axes[0].legend(fontsize="small")
    return fig


def _legend(row: str, points: pd.DataFrame) -> str:
    """A curve's legend: its row and its pairs (one figure per point where they differ)."""
    pairs = sorted({int(p) for p in points["pairs"]}) if "pairs" in points else []
    return f"{row} (n={pairs[0]})" if len(pairs) == 1 else f"{row} (n={pairs[0]}-{pairs[-1]})" if pairs else row


def _error_axis(ax, key: str, label: str, values) -> None:
    """The y axis of an error: logarithmic where the errors span decades (max / median > 20)."""
    from .style import spans_decades

    log = key != "rr_pct" and spans_decades(values)
    if log:
        ax.set_yscale("log", nonpositive="clip")
    ax.set_ylabel(label + (", log scale" if log else ""))
    ax.grid(True, which="both" if log else "major", alpha=0.3)


# --- the report sections --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlainTable:
    """A table of text cells, as every output format prints it (no ranking, no column groups)."""

    name: str
    title: str
    note: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


def _decimals(key: str, synthetic: bool) -> int:
    """The precision of the result tables' column of that number (more on synthetic ground truth)."""
    from .tables import TABLES

    return next(c.shown_decimals(synthetic) for spec in TABLES for c in spec.columns if c.key == key)


def _numbers(record, synthetic: bool = False) -> list[str]:
    out = []
    for key, _ in CURVE_NUMBERS:
        value = float(record[key])
        out.append("–" if not np.isfinite(value) else f"{value:.{_decimals(key, synthetic)}f}")
    return out


def _synthetic(runs: Iterable[Run]) -> bool:
    return any("synthetic" in run.gt_provenance for run in runs)


_NUMBER_HEADER = tuple(label for _, label in CURVE_NUMBERS)


def _x_text(x: float) -> str:
    return f"{x:g}"


def on_common_pairs(series: Series) -> Series:
    """The series with every point cut to the pairs (seed and id) all its points have, so that a clean point
    of 50 pairs is never joined to noisy points of 10."""
    from dataclasses import replace

    from .paired import pair_keys

    keys = [set(pair_keys(run)) for _, run in series.points]
    common = set.intersection(*keys) if keys else set()
    if not common or all(len(k) == len(common) for k in keys):
        return series
    points = tuple((x, replace(run, pairs=run.pairs[np.isin(pair_keys(run), list(common))].reset_index(drop=True)))
                   for x, run in series.points)
    return replace(series, points=points)


def extra_sections(runs: Iterable[Run], thresholds: Thresholds = DEFAULT_THRESHOLDS,
                   figures: bool = True, compared=None) -> tuple[list[PlainTable], list[tuple[str, object]]]:
    """The robustness, distance and sequence tables of ``runs``, and (with ``figures``) their figures as
    (file stem, matplotlib Figure); with ``compared`` (:func:`~regbench.reports.tables.comparison`), the
    critical-difference tables across splits too (their figures are :mod:`regbench.reports.cd`'s)."""
    from .style import row_colours

    runs = unique_runs(runs)
    colours = row_colours(run.row for run in runs)  # the ECDF figures' colours, row for row
    tables: list[PlainTable] = []
    figs: list[tuple[str, object]] = []
    if compared is not None:
        from .cd import critical_differences

        tables += [cd_table(result) for result in critical_differences(compared, thresholds)]
    for series in robustness_series(runs):
        series = on_common_pairs(series)
        frame = robustness_frame(series, thresholds)
        synthetic = _synthetic(run for _, run in series.points)
        rows = tuple((r["row"], _x_text(r["x"]) + (" (clean)" if r["clean"] else ""), r["split"],
                      *_numbers(r, synthetic), str(r["pairs"])) for r in frame.to_dict("records"))
        tables.append(PlainTable(f"robustness_{series.parameter}_{series.base}", series.title,
                                 f"One line per row; the clean split ({series.base}) is the first point, at 0. "
                                 f"Success: {thresholds.label()}; medians over all pairs, isotropic convention.",
                                 ("Row", series.parameter, "Split", *_NUMBER_HEADER, "Pairs"), rows))
        if figures:
            figs.append((f"robustness_{series.parameter}_{series.base}", robustness_figure(series, frame, colours)))
    groups = by_group(runs)
    for group, members in distance_groups(runs).items():
        frame = distance_frame(members, thresholds)
        if frame.empty:
            continue
        rows = tuple((r["row"], f"{r['lo_m']:.1f}–{r['hi_m']:.1f}", str(r["pairs"]), *_numbers(r, _synthetic(members)))
                     for r in frame.to_dict("records"))
        tables.append(PlainTable(f"distance_{group}", f"Error against pair distance, split {group}",
                                 "Pairs binned by the length of their ground-truth translation (bin edges at the "
                                 f"quantiles of all pairs). Success: {thresholds.label()}.",
                                 ("Row", "Distance (m)", "Pairs", *_NUMBER_HEADER), rows))
        if figures:
            figs.append((f"distance_{group}", distance_figure(group, frame, colours)))
    for group, members in groups.items():
        frame = sequence_frame(members, thresholds)
        if frame.empty:
            continue
        rows = tuple((r["row"], str(r["sequence"]), str(r["pairs"]), *_numbers(r, _synthetic(members)))
                     for r in frame.to_dict("records"))
        tables.append(PlainTable(f"sequences_{group}", f"Per sequence, split {group}",
                                 f"Success: {thresholds.label()}; medians over each sequence's pairs.",
                                 ("Row", "Sequence", "Pairs", *_NUMBER_HEADER), rows))
    from . import odometry

    rows = odometry.odometry_rows(runs)
    if rows:
        tables.append(PlainTable("odometry", odometry.TITLE, odometry.NOTE, odometry.HEADER, rows))
    return tables, figs


def cd_table(result) -> PlainTable:
    """A critical-difference analysis (:class:`regbench.reports.cd.CriticalDifference`) as a plain table: each
    row's average rank, best first."""
    from .cd import MEASURES

    order = np.argsort(result.ranks, kind="stable")
    rows = tuple((result.rows[i], f"{result.ranks[i]:.2f}") for i in order)
    note = (f"Average rank of each row by {MEASURES[result.measure][0]} over the splits {', '.join(result.groups)} "
            f"(1 = best; ties share the mean rank). Friedman chi2 = {result.chi2:.2f}, p = {result.p:.3g}; rows "
            f"whose average ranks differ by less than the Nemenyi critical difference {result.cd:.2f} (alpha = "
            f"{result.alpha:g}, Demšar 2006) cannot be told apart"
            + ("" if result.p < result.alpha else "; Friedman's test finds no difference, so neither can Nemenyi's")
            + ".")
    return PlainTable(f"cd_{result.measure}", f"Critical difference across splits: {MEASURES[result.measure][0]}",
                      note, ("Row", "Average rank"), rows)
