"""Render the report tables as Markdown (GitHub), CSV (tidy, one row per method and split) or LaTeX (booktabs)."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Any

from ..errors import RegbenchError, UnknownNameError
from ..metrics.pose_error import DEFAULT_THRESHOLDS, PAIR_COLUMNS, Thresholds
from . import FORMATS, escape
from .paired import TIE_MARK, ReportOptions
from .tables import Run, Table, build_tables, comparison, provenance_by_split, unique_runs

MARKUP = {
    "md": {"best": "**{}**", "tie": "**{}** " + TIE_MARK, "": "{}"},
    "latex": {"best": "\\textbf{{{}}}", "tie": "\\textbf{{{}}}$^{{\\approx}}$", "": "{}"},
    "html": {"best": "{}", "tie": "{} " + TIE_MARK, "": "{}"},  # the page marks cells with a class too
}
PLUS_MINUS = {"md": " ± ", "latex": " $\\pm$ ", "html": " ± "}
NAN_TEXT = {"md": "–", "latex": "--", "html": "–"}
PUBLISHED_MARKUP = {"md": "*{}*", "latex": "\\textit{{{}}}", "html": "{}"}


def conventions(thresholds: Thresholds) -> list[str]:
    """The sentences that say how every number of the report was computed."""
    return [
        "Paper convention (DCP / VCR-Net, the PosDiffNet tables): R_est and R_gt are each converted to Euler angles "
        "(scipy order 'zyx', degrees) and the per-axis differences are wrapped into (-180, 180] (the released "
        "PosDiffNet code does not wrap); MAE and RMSE are pooled over pairs x 3 axes. Translation likewise on the "
        "three components of t, printed in cm.",
        "Isotropic convention (GeoTransformer): RRE = `arccos((trace(R_est^T R_gt) - 1) / 2)` in degrees, "
        "RTE = `||t_est - t_gt||`, printed in cm.",
        "All pairs count in both conventions; a failed pair is scored at its initial guess and never counts as a "
        "registration success.",
        f"Registration recall: a pair succeeds when {thresholds.label()}; RR is the share of all pairs, "
        "TE / RE are averaged over the successful pairs.",
        "Numbers print with the paper's precision: RTE and RRE (and TE / RE) with two decimals, three on splits "
        "whose ground truth is synthetic (the paper's SE(3) tables).",
        "Rows are runs, named by their label or, unlabelled, their method; several seeds of one method and split "
        "are one row (its numbers the mean over the seeds). Per split and column, the best value is in bold, "
        "compared as printed, and so is every row a paired test does not find significantly worse (marked "
        f"{TIE_MARK}; each table's footnote says which tests). Published rows (marked with a dagger) and the "
        "identity's recall (the floor) are never ranked. Blank cells: no run of that row on that split; a dash: "
        "no value (e.g. no successful pair).",
    ]


def input_by_split(runs: list[Run]) -> dict[str, str]:
    """What every method of each split was given (``full scans`` or the ``[input]`` setting), from the runs."""
    return {run.split_group: describe_input((run.meta.get("split_config") or {}).get("input")) for run in runs}


def describe_input(setting: dict[str, Any] | None) -> str:
    """One line from a run's recorded ``[input]`` setting (``split_config.input``, as
    :class:`regbench.datasets.method_input.InputParams` resolved it): ``full scans`` or ``1024 points per cloud
    (random subset, padded)``. Runs recorded before the setting existed have none: full scans."""
    points = int((setting or {}).get("points") or 0)
    if points <= 0:
        return "full scans"
    rule = "random subset" if setting.get("sampling", "random") == "random" else "first points in file order"
    return f"{points} points per cloud ({rule}{', padded' if setting.get('pad', True) else ''})"


def _run_notes(runs: list[Run]) -> list[str]:
    notes = []
    for run in runs:
        missing = int(run.pairs[list(PAIR_COLUMNS)].isna().any(axis=1).sum())
        if missing:
            notes.append(f"run {run.run_id}: {missing} pair(s) have no stored errors, so its accuracy numbers are NaN")
        rule = ((run.meta.get("split_config") or {}).get("dataset") or {}).get("missing_fragments")
        if rule == "miss":
            absent = int(run.pairs["error"].astype(str).str.startswith("not evaluated:").sum()) \
                if "error" in run.pairs else 0
            notes.append(f"run {run.run_id}: gt.log pairs whose fragments are missing count as misses, so the "
                         f"recall is over the published pairs ({absent} such pair(s))")
        elif rule == "drop":
            notes.append(f"run {run.run_id}: gt.log pairs whose fragments are missing were left out "
                         f"(-s missing_fragments=drop), so the recall is over the pairs present, not the published "
                         f"denominator")
    return notes


def _cell_text(record, decimals: int, fmt: str, style: str = "pm") -> str:
    """A number as printed: the value, then its interval (``12.30 ± 1.40``, half the interval's width, or
    ``12.30 [10.90, 13.70]``), or for a row of several seeds the standard deviation over them (``± 0.40``)."""
    value = float(record.value)
    if math.isnan(value):
        return NAN_TEXT[fmt]
    text = f"{value:.{decimals}f}"
    lo, hi = float(getattr(record, "lo", math.nan)), float(getattr(record, "hi", math.nan))
    std, seeds = float(getattr(record, "std", math.nan)), int(getattr(record, "seeds", 1))
    if seeds > 1 and math.isfinite(std):
        text += f"{PLUS_MINUS[fmt]}{std:.{decimals}f}"
        if style == "interval" and math.isfinite(lo):
            text += f" [{lo:.{decimals}f}, {hi:.{decimals}f}]"
    elif math.isfinite(lo) and math.isfinite(hi):
        text += (f"{PLUS_MINUS[fmt]}{(hi - lo) / 2:.{decimals}f}" if style == "pm"
                 else f" [{lo:.{decimals}f}, {hi:.{decimals}f}]")
    return MARKUP[fmt][record.mark].format(text)


def row_display(table: Table, name: str) -> str:
    """A row's name as printed: a row of several seeds says how many."""
    seeds = table.values.loc[table.values["row"] == name, "seeds"]
    most = int(seeds.max()) if len(seeds) else 1
    return f"{name} ({most} seeds)" if most > 1 else name


def _grid(table: Table, fmt: str, style: str = "pm") -> list[tuple[str, list[str]]]:
    """Body rows as (row name, cells): the measured rows (label, else method), the reference rows (the
    identity's recall), then the published ones; the cells are each split group's columns in order. Published
    numbers print as the paper printed them."""
    cells = {(r.row, r.split, r.column): r for r in table.values.itertuples(index=False)}
    rows = []
    for name in table.rows:
        row = []
        for split in table.splits:
            for column in table.spec.columns:
                found = cells.get((name, split, column.key))
                row.append("" if found is None else _cell_text(found, table.decimals(column, split), fmt, style))
        rows.append((row_display(table, name), row))
    for name, texts in table.reference:
        rows.append((name, ["" if (split, c.key) not in texts else PUBLISHED_MARKUP[fmt].format(texts[(split, c.key)])
                            for split in table.splits for c in table.spec.columns]))
    for published in table.published:
        row = []
        for split in table.splits:
            for column in table.spec.columns:
                text = published.cells.get((split, column.key))
                row.append("" if text is None else PUBLISHED_MARKUP[fmt].format(text))
        rows.append((published.name, row))
    return rows


def report_inputs(runs: Iterable[Run], fmt: str, published: Iterable[str]) -> tuple[list[Run], list]:
    """The runs of a report (one per row and split, checked) and the published values it places beside them."""
    from .published import published_values

    if fmt not in FORMATS:
        raise UnknownNameError("report format", fmt, FORMATS)
    runs = unique_runs(runs)
    if not runs:
        raise RegbenchError("no runs to report")
    return runs, [v for spec in published for v in published_values(spec)]


def published_notes(runs: list[Run], thresholds: Thresholds, published: list | None,
                    protocol: dict[str, str] | None = None) -> list[str]:
    from .published import unplaced_notes

    return (unplaced_notes(published, sorted({run.split_group for run in runs}), thresholds, protocol)
            if published else [])


def comparison_notes(compared, options: ReportOptions) -> list[str]:
    """What the rows were compared on, and how the intervals were made."""
    lines = []
    left = [c for c in compared.counts if c.left_out]
    if options.pairs == "common":
        lines.append("Rows are compared on the pairs common to every row of their column group (--pairs common); "
                     + (f"{len(left)} row(s) had pairs left out (see the pair counts)." if left else
                        "no row had pairs left out."))
    else:
        lines.append("Rows are shown on all their pairs (--pairs all); a column group whose rows are over "
                     "different pairs is not ranked.")
    if options.ci is None:
        lines.append("No intervals (--no-ci).")
    else:
        shown = "± half the interval's width" if options.ci_style == "pm" else "[low, high]"
        lines.append(f"Intervals: {100 * options.ci:g} % percentile bootstrap over {compared.bootstrap}, "
                     f"{options.resamples} resamples, seed {options.seed}, printed as {shown}; rows over the same "
                     f"pairs share the draws. Rows of several seeds print the mean ± the "
                     f"standard deviation over the seeds.")
    return lines + compared.notes


def pair_count_rows(compared) -> list[list[str]]:
    return [[c.group, c.row, str(c.stored), str(c.used), str(c.left_out)] for c in compared.counts]


# --- Markdown -------------------------------------------------------------------------------------------------

def _md_escape(text: str) -> str:
    return escape.markdown(text)


def _md_table(header: list[str], rows: list[list[str]], numeric: bool = True) -> list[str]:
    """A GitHub table; ``numeric`` right-aligns every column but the first."""
    aligns = [":--" if (i == 0 or not numeric) else "--:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(aligns) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _md_comparison(compared, options: ReportOptions) -> list[str]:
    lines = ["", "## Pairs compared", ""] + [f"- {note}" for note in comparison_notes(compared, options)] + [""]
    return lines + _md_table(["split", "row", "pairs", "compared", "left out"],
                             [[_md_escape(c) for c in row] for row in pair_count_rows(compared)], numeric=False)


def _md_header(runs: list[Run], thresholds: Thresholds) -> list[str]:
    lines = ["# regbench report", "", "## Conventions", ""]
    lines += [f"- {sentence}" for sentence in conventions(thresholds)]
    lines += ["", f"Recall thresholds: {thresholds.label()}.", "", "## Ground truth and input per split", ""]
    descriptions = {run.split_group: run.meta.get("split_description") for run in runs}
    inputs = input_by_split(runs)
    for split, provenance in provenance_by_split(runs).items():
        description = f" — {descriptions[split]}" if descriptions.get(split) else ""
        lines.append(f"- `{_md_escape(split)}`: {_md_escape(provenance)}; input: {_md_escape(inputs[split])}"
                     f"{_md_escape(description)}")
    lines += ["", f"## Runs ({len(runs)})", ""]
    rows = [[_md_escape(run.run_id), _md_escape(run.label or ""), _md_escape(run.method), _md_escape(run.split_group),
             str(run.meta.get("seed", "")), str(run.meta.get("created", "")), _md_escape(run.meta.get("device", "")),
             str(run.meta.get("threads", "")), str(len(run.pairs)), str(int((run.pairs["status"] != "ok").sum()))]
            for run in runs]
    lines += _md_table(["run id", "label", "method", "split", "seed", "created", "device", "threads", "pairs", "failed"],
                       rows, numeric=False)
    notes = _run_notes(runs)
    if notes:
        lines += ["", "Notes:", ""] + [f"- {note}" for note in notes]
    return lines


def _md_render(table: Table, thresholds: Thresholds, style: str = "pm") -> list[str]:
    spec = table.spec
    header = ["Method"] + [f"{_md_escape(split)}<br>{c.family} {c.stat}".rstrip()
                           for split in table.splits for c in spec.columns]
    rows = [[_md_escape(name)] + row for name, row in _grid(table, "md", style)]
    lines = [f"## {spec.title}", "", spec.note.format(thresholds=thresholds.label()), "", *_md_table(header, rows)]
    footnotes = table.footnotes()
    return lines + (["", *(f"{note}  " for note in footnotes)] if footnotes else [])


def _md_plain(table) -> list[str]:
    rows = [[_md_escape(cell) for cell in row] for row in table.rows]
    return [f"## {table.title}", "", table.note, "", *_md_table([_md_escape(h) for h in table.header], rows)]


# --- LaTeX ----------------------------------------------------------------------------------------------------

def _tex(text: str) -> str:
    return escape.latex(text).replace("(deg)", "($^\\circ$)")


def _spans(labels: list[str], start: int) -> list[tuple[str, int, int]]:
    """Runs of equal consecutive labels as (label, first column, last column), columns counted from ``start``."""
    spans: list[tuple[str, int, int]] = []
    for i, label in enumerate(labels, start):
        if spans and spans[-1][0] == label:
            spans[-1] = (label, spans[-1][1], i)
        else:
            spans.append((label, i, i))
    return spans


def _multicolumns(spans: list[tuple[str, int, int]]) -> str:
    return " & ".join(f"\\multicolumn{{{hi - lo + 1}}}{{c}}{{{_tex(label)}}}" for label, lo, hi in spans)


def _cmidrules(spans: list[tuple[str, int, int]]) -> str:
    return " ".join(f"\\cmidrule(lr){{{lo}-{hi}}}" for _, lo, hi in spans)


def _latex_render(table: Table, thresholds: Thresholds, style: str = "pm") -> list[str]:
    """A booktabs table like the paper's: split groups, then quantity (with unit), then statistic."""
    spec = table.spec
    k, n = len(spec.columns), len(table.splits)
    split_spans = [(split, 2 + i * k, 1 + (i + 1) * k) for i, split in enumerate(table.splits)]
    family_spans = [span for i in range(n) for span in _spans([c.family for c in spec.columns], 2 + i * k)]
    lines = ["\\begin{table}[htbp]", "\\centering", "\\small",
             f"\\begin{{tabular}}{{l {' '.join(['c' * k] * n)}}}", "\\toprule",
             " & " + _multicolumns(split_spans) + " \\\\", _cmidrules(split_spans)]
    if any(c.stat for c in spec.columns):
        stats = [f"\\textit{{{_tex(c.stat)}}}" if c.stat else "" for c in spec.columns] * n
        lines += [" & " + _multicolumns(family_spans) + " \\\\", _cmidrules(family_spans),
                  "Method & " + " & ".join(stats) + " \\\\"]
    else:
        lines.append("Method & " + _multicolumns(family_spans) + " \\\\")
    lines.append("\\midrule")
    grid = _grid(table, "latex", style)
    for i, (name, row) in enumerate(grid):
        if i == len(table.rows) and i:
            lines.append("\\midrule")  # the published rows, apart from the measured ones
        lines.append(" & ".join([_tex(name), *(_tex_cell(cell) for cell in row)]) + " \\\\")
    caption = f"{spec.title}. {spec.note.format(thresholds=thresholds.label())}"
    lines += ["\\bottomrule", "\\end{tabular}"]
    lines += [f"\\par\\footnotesize {_tex(note)}" for note in table.footnotes()]
    label = re.sub(r"[^A-Za-z0-9]+", "_", spec.name).strip("_")
    lines += [f"\\caption{{{_tex(caption)}}}", f"\\label{{tab:regbench_{label}}}", "\\end{table}"]
    return lines


def _tex_cell(cell: str) -> str:
    """A rendered cell: marks are LaTeX already; only a published value's approximation sign needs escaping."""
    return cell.replace("∼", "$\\sim$").replace("–", "--")


def _latex_plain(table) -> list[str]:
    k = len(table.header)
    lines = ["\\begin{table}[htbp]", "\\centering", "\\small", f"\\begin{{tabular}}{{l{'c' * (k - 1)}}}",
             "\\toprule", " & ".join(_tex(h) for h in table.header) + " \\\\", "\\midrule"]
    lines += [" & ".join(_tex(c) for c in row) + " \\\\" for row in table.rows]
    label = re.sub(r"[^A-Za-z0-9]+", "_", table.name).strip("_")
    lines += ["\\bottomrule", "\\end{tabular}", f"\\caption{{{_tex(table.title + '. ' + table.note)}}}",
              f"\\label{{tab:regbench_{label}}}", "\\end{table}"]
    return lines


def _latex_header(runs: list[Run], thresholds: Thresholds) -> list[str]:
    lines = ["% regbench report (needs \\usepackage{booktabs})", "% Conventions:"]
    lines += [f"% - {sentence}" for sentence in conventions(thresholds)]
    lines.append(f"% Recall thresholds: {thresholds.label()}")
    lines.append("% Ground truth and input per split:")
    inputs = input_by_split(runs)
    lines += [f"% - {split}: {provenance}; input: {inputs[split]}" for split, provenance in provenance_by_split(runs).items()]
    lines.append("% Runs:")
    lines += [f"% - {run.run_id}: {run.row} ({run.method}) on {run.split_group} (seed {run.meta.get('seed', '?')}, "
              f"device {run.meta.get('device', '?')}, created {run.meta.get('created', '?')})" for run in runs]
    lines += [f"% Note: {note}" for note in _run_notes(runs)]
    # a comment ends at a newline: every line above must stay one line, or what follows it is LaTeX
    return [escape.latex_comment(line) for line in lines]


# --- the report -----------------------------------------------------------------------------------------------

def csv_frame(compared, thresholds: Thresholds):
    """One row per (row, column group): every number in report units, with ``KEY_lo`` / ``KEY_hi`` (the
    interval), ``KEY_std`` (over seeds), ``seeds`` and ``pairs_compared``."""
    frame = compared.frame(thresholds).copy()
    used = {(c.row, c.group): c.used for c in compared.counts}
    frame["pairs_compared"] = [used.get((r, g), 0) for r, g in zip(frame["row"], frame["split"])]
    return frame


def build_text_report(runs: Iterable[Run], fmt: str = "md",
                      thresholds: Thresholds = DEFAULT_THRESHOLDS,
                      published: Iterable[str] = (), options: ReportOptions | None = None) -> str:
    """The report as Markdown, LaTeX or CSV (:func:`regbench.reports.render.build_report` documents the arguments;
    the HTML page is :mod:`regbench.reports.html`)."""
    from .curves import extra_sections

    runs, values = report_inputs(runs, fmt, published)
    options = options or ReportOptions()
    compared = comparison(runs, thresholds, options)
    if fmt == "csv":
        return escape.csv_frame(csv_frame(compared, thresholds)).to_csv(index=False)
    tables = build_tables(runs, thresholds, values, options, compared)
    extra = extra_sections(runs, thresholds, figures=False, compared=compared)[0]
    notes = published_notes(runs, thresholds, values, compared.protocol_ok)
    style = options.ci_style
    if fmt == "md":
        lines = _md_header(runs, thresholds)
        lines += (["", "Published numbers:", ""] + [f"- {note}" for note in notes]) if notes else []
        lines += _md_comparison(compared, options)
        for table in tables:
            lines += ["", *_md_render(table, thresholds, style)]
        for table in extra:
            lines += ["", *_md_plain(table)]
    else:
        lines = _latex_header(runs, thresholds)
        lines += [escape.latex_comment(f"% Published: {note}") for note in notes]
        lines += [escape.latex_comment(f"% Pairs: {note}") for note in comparison_notes(compared, options)]
        lines += ["% Pair counts (split, row, pairs, compared, left out):"]
        lines += [escape.latex_comment(f"% - {', '.join(row)}") for row in pair_count_rows(compared)]
        for table in tables:
            lines += ["", *_latex_render(table, thresholds, style)]
        for table in extra:
            lines += ["", *_latex_plain(table)]
    return "\n".join(lines) + "\n"
