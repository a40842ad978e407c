"""The paired comparison of two runs on the pairs both have (``regbench compare RUN_A RUN_B``).

Per number of the accuracy and recall tables: A, B and A - B with a bootstrap interval of the difference (the
same draws for both runs, so the interval is paired); the tests (Wilcoxon signed-rank on the per-pair RTE and
RRE, exact McNemar on success, Holm-corrected over the three); wins, ties and losses per pair; the pairs where
the two disagree most, each with the ``regbench show`` command of both runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import RegbenchError
from ..metrics.pose_error import Thresholds
from . import stats
from .paired import ReportOptions, bootstrap_kind, pair_keys, pair_stats, quantities, sequences_of
from .tables import TABLES, Run

DISAGREE = 10
# the tests of a comparison: (label, quantity, test)
FAMILY = (("RTE", "rte", "wilcoxon"), ("RRE", "rre", "wilcoxon"), ("success", "success", "mcnemar"))


@dataclass
class PairedComparison:
    a: Run
    b: Run
    keys: np.ndarray  # the common pair keys, sorted
    only_a: int
    only_b: int
    numbers: list[tuple]  # (label, key, A, B, A - B, lo, hi)
    tests: list[tuple]  # (label, TestResult, Holm-adjusted p)
    wins: list[tuple]  # (what, A better, ties, B better)
    disagreements: list[tuple]  # (pair id, score A, score B, idx A, idx B)
    bootstrap: str
    options: ReportOptions
    thresholds: Thresholds


def _labels() -> dict[str, str]:
    out = {}
    for spec in TABLES:
        for c in spec.columns:
            prefix = {"paper": "paper ", "isotropic": "iso "}.get(spec.name, "")
            out.setdefault(c.key, f"{prefix}{c.family} {c.stat}".strip())
    return out


def compare_runs(a: Run, b: Run, thresholds: Thresholds, options: ReportOptions | None = None) -> PairedComparison:
    """Compare two runs on their common pairs; refuses runs that share none."""
    options = options or ReportOptions()
    keys_a, keys_b = pair_keys(a), pair_keys(b)
    common = np.intersect1d(keys_a, keys_b)
    if common.size == 0:
        raise RegbenchError(f"runs {a.run_id} and {b.run_id} share no pair (pairs are matched by seed and pair id: "
                            f"seeds {a.meta.get('seed', 0)} and {b.meta.get('seed', 0)}); nothing to compare")
    order_a, order_b = np.argsort(keys_a, kind="stable"), np.argsort(keys_b, kind="stable")
    ia = order_a[np.searchsorted(keys_a[order_a], common)]
    ib = order_b[np.searchsorted(keys_b[order_b], common)]
    pa, pb = a.pairs.iloc[ia].reset_index(drop=True), b.pairs.iloc[ib].reset_index(drop=True)
    qa, qb = quantities(pa, thresholds), quantities(pb, thresholds)
    sa, sb = pair_stats(qa), pair_stats(qb)
    clusters = sequences_of(common)
    counts = None
    if options.ci is not None:
        rng = stats.rng_for(options.seed, "compare", str(common.size))
        counts = stats.Draws(stats.resample_counts(common.size, options.resamples, rng,
                                                   clusters if len(set(clusters)) > 1 else None))
        rep_a, rep_b = stats.replicates(sa, counts), stats.replicates(sb, counts)
    labels = _labels()
    numbers = []
    for key in sa:
        va, vb = sa[key].value(), sb[key].value()
        lo = hi = float("nan")
        if counts is not None:
            lo, hi = stats.interval(rep_a[key] - rep_b[key], options.ci)
        numbers.append((labels.get(key, key), key, va, vb, va - vb, lo, hi))
    results = [stats.mcnemar(qa[q] > 0, qb[q] > 0) if test == "mcnemar" else stats.wilcoxon(qa[q], qb[q])
               for _, q, test in FAMILY]
    adjusted = stats.holm([r.p for r in results])
    tests = [(label, r, p) for (label, _, _), r, p in zip(FAMILY, results, adjusted)]
    wins = []
    for what, q, lower in (("RTE", "rte", True), ("RRE", "rre", True), ("success", "success", False)):
        x, y = qa[q], qb[q]
        better_a = int(((x < y) if lower else (x > y)).sum())
        better_b = int(((y < x) if lower else (y > x)).sum())
        wins.append((what, better_a, common.size - better_a - better_b, better_b))
    score_a = np.fmax(qa["rte"] / thresholds.trans_m, qa["rre"] / thresholds.rot_deg)
    score_b = np.fmax(qb["rte"] / thresholds.trans_m, qb["rre"] / thresholds.rot_deg)
    gap = np.abs(score_a - score_b)
    top = np.argsort(-np.where(np.isnan(gap), np.inf, gap), kind="stable")[:DISAGREE]
    disagreements = [(str(pa["pair_id"].iloc[i]), float(score_a[i]), float(score_b[i]), int(pa["idx"].iloc[i]),
                      int(pb["idx"].iloc[i])) for i in top]
    return PairedComparison(a, b, common, int(np.setdiff1d(keys_a, common).size),
                            int(np.setdiff1d(keys_b, common).size), numbers, tests, wins, disagreements,
                            bootstrap_kind([common]), options, thresholds)


def _fmt(value: float, decimals: int = 3) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{decimals}f}"


def _p(value: float) -> str:
    return "–" if not np.isfinite(value) else (f"{value:.2g}" if value < 0.001 else f"{value:.4f}")


def render(c: PairedComparison) -> str:
    """The comparison as Markdown."""
    from .html import show_command

    a, b = c.a, c.b
    lines = [f"# regbench compare: A = {a.row} ({a.run_id}) against B = {b.row} ({b.run_id})", "",
             f"- A: {a.method} on `{a.split}`, seed {a.meta.get('seed', 0)}; B: {b.method} on `{b.split}`, seed "
             f"{b.meta.get('seed', 0)}.",
             f"- {c.keys.size} common pairs (matched by seed and pair id); dropped because only one run has them: "
             f"{c.only_a} of A's, {c.only_b} of B's.",
             f"- Recall success: {c.thresholds.label()}."]
    if (a.meta.get("split_config") or {}) != (b.meta.get("split_config") or {}):
        lines.append("- The runs' splits differ (their parameters or perturbations): the pairs share ids and scans, "
                     "not their perturbations.")
    if c.options.ci is None:
        lines.append("- No intervals (--no-ci).")
    else:
        lines.append(f"- Intervals of A - B: {100 * c.options.ci:g} % percentile bootstrap over {c.bootstrap}, "
                     f"{c.options.resamples} resamples, seed {c.options.seed}, the same draws for both runs.")
    lines += ["", "## Numbers", "", "| number | A | B | A - B | interval of A - B |", "|:--|--:|--:|--:|:--|"]
    for label, _, va, vb, d, lo, hi in c.numbers:
        interval = "" if not np.isfinite(lo) else f"[{_fmt(lo)}, {_fmt(hi)}]"
        lines.append(f"| {label} | {_fmt(va)} | {_fmt(vb)} | {_fmt(d)} | {interval} |")
    lines += ["", "## Paired tests", "",
              "Two-sided; Wilcoxon signed-rank on the per-pair isotropic errors, exact McNemar (binomial test on the "
              "discordant pairs) on success; Holm-corrected over these three.", "",
              "| test | on | pairs | statistic | p | p (Holm) | verdict |", "|:--|:--|--:|--:|--:|--:|:--|"]
    for label, result, p in c.tests:
        if not result.done:
            verdict = result.note
        else:
            verdict = (f"differ at alpha = {c.options.alpha:g}" if p < c.options.alpha else "no significant difference")
        name = "Wilcoxon signed-rank" if result.test == "wilcoxon" else "exact McNemar"
        lines.append(f"| {name} | {label} | {result.n} | {_fmt(result.statistic, 1)} | {_p(result.p)} | {_p(p)} | "
                     f"{verdict} |")
    lines += ["", "## Wins, ties, losses (per pair, A's view)", "", "| on | A better | tie | B better |",
              "|:--|--:|--:|--:|"]
    lines += [f"| {what} | {w} | {t} | {lo} |" for what, w, t, lo in c.wins]
    lines += ["", f"## The {len(c.disagreements)} pairs where they disagree most", "",
              f"Score: max(RTE / {c.thresholds.trans_m:g} m, RRE / {c.thresholds.rot_deg:g} deg); above 1 is a "
              "miss.", "", "| pair | score A | score B | draw A | draw B |", "|:--|--:|--:|:--|:--|"]
    for pair, x, y, ia, ib in c.disagreements:
        lines.append(f"| {pair} | {_fmt(x, 2)} | {_fmt(y, 2)} | `{show_command(a, ia)}` | `{show_command(b, ib)}` |")
    return "\n".join(lines) + "\n"
