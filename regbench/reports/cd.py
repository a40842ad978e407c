"""The critical-difference diagram across the splits of a report (Demšar 2006): Friedman's test over the
rows' recall on every column group all of them ran, then Nemenyi's critical difference of average ranks.

Drawn when at least 3 rows and 3 column groups are complete (every row has a value in every group). Rows
whose average ranks differ by less than the critical difference are joined by a bar: the test cannot tell them
apart. The figure is written as ``cd_<measure>.png`` / ``.svg`` beside a Markdown report and inline in HTML.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from . import stats

MIN_ROWS = MIN_GROUPS = 3
MEASURES = {"rr_pct": ("registration recall", True), "iso_rte_median_cm": ("median RTE", False)}


@dataclass(frozen=True)
class CriticalDifference:
    measure: str
    rows: list[str]
    groups: list[str]
    ranks: np.ndarray  # (k,) average ranks, 1 = best
    chi2: float
    p: float
    cd: float
    alpha: float

    @property
    def title(self) -> str:
        label = MEASURES[self.measure][0]
        return (f"Critical difference, {label} over {len(self.groups)} splits (Friedman p = {self.p:.3g}; Nemenyi "
                f"CD = {self.cd:.2f} at alpha = {self.alpha:g})")

    def cliques(self) -> list[tuple[int, int]]:
        """Maximal runs (first, last) of rows in rank order whose ranks lie within the critical difference."""
        order = np.argsort(self.ranks, kind="stable")
        r = self.ranks[order]
        out = []
        for i in range(len(r)):
            j = i
            while j + 1 < len(r) and r[j + 1] - r[i] < self.cd:
                j += 1
            if j > i and not any(a <= i and j <= b for a, b in out):
                out.append((i, j))
        return out


def critical_difference(summary: pd.DataFrame, measure: str = "rr_pct",
                        alpha: float = stats.ALPHA) -> CriticalDifference | None:
    """From a :func:`~regbench.reports.tables.row_frame`: the analysis over the groups every row has, or None
    where fewer than 3 rows or 3 groups are complete."""
    value = {(r, g): float(v) for r, g, v in zip(summary["row"], summary["split"], summary[measure])
             if np.isfinite(v)}
    rows = [r for r in dict.fromkeys(summary["row"]) if any(k[0] == r for k in value)]
    groups = [g for g in dict.fromkeys(summary["split"]) if all((r, g) in value for r in rows)]
    if len(rows) < MIN_ROWS or len(groups) < MIN_GROUPS:
        return None
    scores = np.array([[value[(r, g)] for r in rows] for g in groups])
    higher = MEASURES[measure][1]
    ranks = stats.average_ranks(scores, higher)
    if np.ptp(scores, axis=1).max() == 0:  # every split ties every row: Friedman's statistic is undefined
        chi2, p = 0.0, 1.0
    else:
        chi2, p = stats.friedman(scores)
    return CriticalDifference(measure, rows, groups, ranks, chi2, p, stats.nemenyi_cd(len(rows), len(groups), alpha),
                              alpha)


def cd_figure(result: CriticalDifference):
    """Demšar's diagram: an axis of average ranks (1 at the left), each row's name on a leader line, a bar
    of the critical difference's length, and thick bars joining rows the test cannot tell apart."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    k = len(result.rows)
    half = (k + 1) // 2
    fig = Figure(figsize=(8.0, 1.6 + 0.32 * half))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.80))
    fig.suptitle(result.title, fontsize=9)
    margin = max(2.0, 0.45 * k)  # room for the row names beside the axis
    ax.set_xlim(1 - margin, k + margin)
    ax.set_ylim(-(half + 1.2), 1.6)
    ax.axis("off")
    ax.hlines(0, 1, k, color="black", lw=1)
    for r in range(1, k + 1):
        ax.vlines(r, 0, 0.15, color="black", lw=1)
        ax.text(r, 0.25, str(r), ha="center", va="bottom", fontsize=8)
    ax.hlines(1.1, 1, 1 + result.cd, color="black", lw=1.5)
    ax.text(1 + result.cd / 2, 1.2, f"CD = {result.cd:.2f}", ha="center", va="bottom", fontsize=8)
    order = np.argsort(result.ranks, kind="stable")
    for place, i in enumerate(order):
        rank = result.ranks[i]
        left = place < half
        level = -(place + 1) * 0.8 if left else -(k - place) * 0.8
        end = 0.6 if left else k + 0.4
        ax.plot([rank, rank, end], [0, level, level], color="black", lw=0.8)
        ax.text(end - 0.05 if left else end + 0.05, level, f"{result.rows[i]} ({rank:.2f})", fontsize=8,
                ha="right" if left else "left", va="center")
    for n, (a, b) in enumerate(result.cliques()):
        lo, hi = result.ranks[order[a]], result.ranks[order[b]]
        y = -0.25 - 0.18 * n
        ax.hlines(y, lo - 0.03, hi + 0.03, color="tab:red", lw=3)
    return fig


def critical_differences(compared, thresholds) -> list[CriticalDifference]:
    """The analyses of a report's compared rows (:func:`~regbench.reports.tables.comparison`), by recall and by
    median RTE, where at least 3 rows ran 3 column groups."""
    summary = compared.frame(thresholds)
    out = [critical_difference(summary, measure) for measure in MEASURES]
    return [result for result in out if result is not None]
