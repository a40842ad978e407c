"""The report as one self-contained HTML page: every table (sortable), the figures inline as SVG, the run
provenance, and each run's worst pairs with the ``regbench show`` command that draws them.

The page loads nothing: no network, no fonts, no script but the few lines below that sort a table when its
header is clicked. It reads on a laptop screen (wide tables scroll sideways) and prints to PDF (tables and
figures are kept whole on a page, the sort hints are hidden).
"""

from __future__ import annotations

import html
import json
import re
import shlex
from datetime import UTC, datetime

import numpy as np

from ..commandline import recipe_words, shell_line
from ..metrics.pose_error import Thresholds
from .curves import PlainTable, extra_sections
from .export import conventions, input_by_split, published_notes
from .plots import ecdf_figures, svg_markup
from .tables import Run, Table, build_tables, provenance_by_split

WORST_PAIRS = 10
MONO = ' class="mono"'
ECDF_POINTS = 250  # quantiles per inline ECDF curve: the same picture at a fraction of the size

_CSS = """
:root { --ink: #1d232a; --muted: #5b6570; --rule: #d5dae0; --best: #0b6e4f; --band: #f5f7f9; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--ink);
       margin: 0 auto; padding: 1.5rem 2rem 4rem; max-width: 1280px; }
h1 { font-size: 1.7rem; margin: 0 0 .3rem; } h2 { font-size: 1.3rem; margin: 2.2rem 0 .6rem;
     border-bottom: 1px solid var(--rule); padding-bottom: .2rem; } h3 { font-size: 1.05rem; margin: 1.4rem 0 .4rem; }
p.note, .muted { color: var(--muted); font-size: .9rem; }
nav ol { columns: 3; font-size: .85rem; margin: .4rem 0 1rem; } nav a { color: inherit; }
.scroll { overflow-x: auto; margin: .4rem 0 1rem; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; font-size: .88rem; }
th, td { padding: .28rem .55rem; border-bottom: 1px solid var(--rule); text-align: right; white-space: nowrap; }
th:first-child, td:first-child, th.text, td.text { text-align: left; }
table.results tbody th { position: sticky; left: 0; background: #fff; }  /* the row name stays in view */
thead th { background: var(--band); border-bottom: 1px solid #aab3bd; font-weight: 600; }
thead tr.groups th { text-align: center; border-left: 1px solid var(--rule); }
thead tr.sort th { cursor: pointer; user-select: none; }
thead tr.sort th[aria-sort="ascending"]::after { content: " ▲"; font-size: .7em; }
thead tr.sort th[aria-sort="descending"]::after { content: " ▼"; font-size: .7em; }
td.best, td.tie { font-weight: 700; color: var(--best); }
tr.published td, tr.published th { font-style: italic; color: var(--muted); background: #fbfbf7; }
td.cmd { font-family: ui-monospace, Menlo, Consolas, monospace; font-size: .78rem; white-space: normal;
         text-align: left; min-width: 28rem; }
td.err { white-space: normal; text-align: left; max-width: 22rem; font-size: .8rem; }
.footnote { font-size: .82rem; color: var(--muted); margin: .2rem 0; }
figure { margin: 1rem 0 1.6rem; } figure svg { max-width: 100%; height: auto; display: block; }
figcaption { font-size: .85rem; color: var(--muted); }
.figures { display: grid; grid-template-columns: repeat(auto-fit, minmax(420px, 1fr)); gap: 0 1.5rem; }
dl.prov { display: grid; grid-template-columns: max-content 1fr; gap: .15rem 1rem; font-size: .85rem; margin: 0; }
dl.prov dt { color: var(--muted); } dl.prov dd { margin: 0; overflow-wrap: anywhere; }
code, dd.mono { font-family: ui-monospace, Menlo, Consolas, monospace; font-size: .82rem; }
.run { border: 1px solid var(--rule); border-radius: 6px; padding: .6rem 1rem 1rem; margin: 1rem 0; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav, .hint { display: none; }
  .scroll { overflow: visible; }
  table { font-size: 6.5pt; width: 100%; } th, td { padding: 1pt 2pt; white-space: normal; }
  table.results tbody th { position: static; }
  td.cmd { min-width: 0; overflow-wrap: anywhere; }
  figure, .scroll, .run { break-inside: avoid; } h2, h3 { break-after: avoid; }
  thead tr.sort th::after { content: "" !important; }
}
"""

# Sort a table by the clicked header cell of its last header row: numbers by data-value, text otherwise,
# blanks last; a second click reverses.
_JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.tHead.rows[table.tHead.rows.length - 1].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener("click", function () {
      var down = th.getAttribute("aria-sort") === "ascending";
      Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", down ? "descending" : "ascending");
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var cell = row.cells[col], v = cell.getAttribute("data-value");
        return v === null ? cell.textContent.trim() : (v === "" ? null : parseFloat(v));
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null || x === "") return 1;
        if (y === null || y === "") return -1;
        var c = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
        return down ? -c : c;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _number_attr(text: str) -> str:
    """The data-value of a cell: its number (for sorting), or "" for a blank or a dash."""
    match = re.search(r"-?\d+(\.\d+)?", text.replace("∼", ""))
    return match.group() if match else ""


def _results_table(table: Table, thresholds: Thresholds, style: str = "pm") -> str:
    from .export import _grid

    spec = table.spec
    k = len(spec.columns)
    marks = {(r.row, r.split, r.column): r.mark for r in table.values.itertuples(index=False)}
    head = ['<tr class="groups"><th></th>' + "".join(f'<th colspan="{k}">{_e(s)}</th>' for s in table.splits)
            + "</tr>"]
    labels = [f"{c.family} {c.stat}".strip() for c in spec.columns] * len(table.splits)
    head.append('<tr class="sort"><th class="text" title="sort">Method</th>'
                + "".join(f'<th title="sort">{_e(label)}</th>' for label in labels) + "</tr>")
    body = []
    for i, (name, cells) in enumerate(_grid(table, "html", style)):
        published = i >= len(table.rows)
        tds = []
        for j, text in enumerate(cells):
            split, column = table.splits[j // k], spec.columns[j % k]
            mark = "" if published else marks.get((table.rows[i], split, column.key), "")
            klass = f' class="{mark}"' if mark else ""
            tds.append(f'<td{klass} data-value="{_number_attr(text)}">{_e(text)}</td>')
        row_class = ' class="published"' if published else ""
        body.append(f'<tr{row_class}><th scope="row" class="text">{_e(name)}</th>{"".join(tds)}</tr>')
    footnotes = "".join(f'<p class="footnote">{_e(note)}</p>' for note in table.footnotes())
    return (f'<h2 id="table-{spec.name}">{_e(spec.title)}</h2>'
            f'<p class="note">{_e(spec.note.format(thresholds=thresholds.label()))}</p>'
            f'<div class="scroll"><table class="results sortable" data-table="{spec.name}">'
            f'<thead>{"".join(head)}</thead><tbody>{"".join(body)}</tbody></table></div>{footnotes}')


def _plain_table(table: PlainTable, anchor: str | None = None, text_columns: int = 1) -> str:
    head = "".join(f'<th class="text">{_e(h)}</th>' if i < text_columns else f"<th>{_e(h)}</th>"
                   for i, h in enumerate(table.header))
    rows = []
    for row in table.rows:
        cells = []
        for i, cell in enumerate(row):
            if i < text_columns:
                cells.append(f'<td class="text">{_e(cell)}</td>')
            else:
                cells.append(f'<td data-value="{_number_attr(cell)}">{_e(cell)}</td>')
        rows.append(f"<tr>{''.join(cells)}</tr>")
    anchor_attr = f' id="{_e(anchor)}"' if anchor else ""
    return (f"<h2{anchor_attr}>{_e(table.title)}</h2><p class=\"note\">{_e(table.note)}</p>"
            f'<div class="scroll"><table class="plain sortable" data-table="{_e(table.name)}">'
            f'<thead><tr class="sort">{head}</tr></thead><tbody>{"".join(rows)}</tbody></table></div>')


def _compact_path(match: re.Match) -> str:
    """A path's coordinates to 0.1 pt (a tenth of a screen pixel at these sizes) and single spaces."""
    d = re.sub(r"-?\d+\.\d+", lambda m: f"{float(m.group()):.1f}".removesuffix(".0"), match.group(1))
    return f' d="{" ".join(d.split())}"'


def _figure(fig, caption: str, index: int) -> str:
    svg = re.sub(r'\sd="([^"]*)"', _compact_path, svg_markup(fig))
    prefix = f"f{index}-"  # ids must stay unique across the inline figures of one page
    svg = re.sub(r'\bid="', f'id="{prefix}', svg)
    svg = svg.replace("url(#", f"url(#{prefix}").replace('href="#', f'href="#{prefix}')
    svg = svg.replace("<svg ", f'<svg role="img" aria-label="{_e(caption)}" ', 1)
    return f'<figure class="plot">{svg}<figcaption>{_e(caption)}</figcaption></figure>'


def _option_values(command: list[str], *names: str) -> list[tuple[str, str]]:
    """(option, value) pairs of the named options in a recorded command line, in order."""
    out, i = [], 0
    while i < len(command):
        word = command[i]
        for name in names:
            if word == name and i + 1 < len(command):
                out.append((name, command[i + 1]))
                i += 1
                break
            if word.startswith(name + "="):
                out.append((name, word.split("=", 1)[1]))
                break
        i += 1
    return out


def show_command(run: Run, idx: int) -> str:
    """The ``regbench show`` command that draws pair ``idx`` of ``run``: with the run's folder, what the method did
    (``regbench show RUN_DIR PAIR_ID``); else the pair as it was evaluated (same split, overrides, perturbations,
    seed and data root)."""
    if run.path is not None:
        pair_id = run.pairs.loc[run.pairs["idx"] == idx, "pair_id"]
        return shlex.join(["regbench", "show", str(run.path), str(pair_id.iloc[0]) if len(pair_id) else str(idx)])
    command = [str(w) for w in run.meta.get("command") or []]
    split = next((v for _, v in _option_values(command, "--split")), run.split)
    overrides = [tuple(v.split("=", 1)) for _, v in _option_values(command, "-s") if "=" in v]
    overrides += [("gt.refine", v) for _, v in _option_values(command, "--gt-refine")]
    data_root = next((v for _, v in _option_values(command, "--data-root")), None)
    words = recipe_words(split=split, split_overrides=overrides,
                         perturb=[v for _, v in _option_values(command, "--perturb")],
                         seed=run.meta.get("seed", 0), data_root=data_root)
    return shell_line(["regbench", "show", *words, "--pair", str(idx), "--out", f"{run.run_id}_pair{idx}.png"])


def worst_pairs(run: Run, thresholds: Thresholds, n: int = WORST_PAIRS):
    """The ``n`` pairs furthest past the recall thresholds: ranked by max(RTE / trans, RRE / rot)."""
    pairs = run.pairs
    rte = pairs["rte_m"].to_numpy(dtype=np.float64)
    rre = pairs["rre_deg"].to_numpy(dtype=np.float64)
    score = np.fmax(rte / thresholds.trans_m, rre / thresholds.rot_deg)
    score = np.where(np.isnan(score), np.inf, score)  # a pair with no stored error is the worst of all
    order = np.argsort(-score, kind="stable")[:n]
    return pairs.iloc[order]


def _run_section(run: Run, thresholds: Thresholds) -> str:
    meta = run.meta
    versions = meta.get("versions") or {}
    items = [
        ("run id", run.run_id), ("label", run.label or "—"), ("method", run.method),
        ("method config", json.dumps(meta.get("method_config", {}), sort_keys=True)),
        ("split", run.split_group), ("ground truth", run.gt_provenance),
        ("seed", meta.get("seed", "")), ("command", shlex.join(str(w) for w in meta.get("command") or [])),
        ("created", meta.get("created", "")), ("git revision", meta.get("git_revision", "")),
        ("versions", ", ".join(f"{k} {v}" for k, v in versions.items())),
        ("machine", f"{meta.get('host', '?')}: {meta.get('cpu', '?')} ({meta.get('cpu_count', '?')} CPUs), "
                    f"{meta.get('platform', '?')}"),
        ("device / threads / workers", f"{meta.get('device', '?')} / {meta.get('threads', '?')} / "
                                       f"{meta.get('workers', '?')}"),
        ("sessions", len(meta.get("sessions") or []) or 1),
        ("pairs", f"{len(run.pairs)} ({int((run.pairs['status'] != 'ok').sum())} failed)"),
    ]
    mono = {"method config", "command", "git revision"}
    dl = "".join(f"<dt>{_e(k)}</dt><dd{MONO if k in mono else ''}>{_e(v)}</dd>" for k, v in items)
    rows = []
    for record in worst_pairs(run, thresholds).to_dict("records"):
        error = record["error"] if isinstance(record.get("error"), str) else ""
        rows.append(
            f'<tr><td data-value="{record["idx"]}">{record["idx"]}</td><td class="text">{_e(record["pair_id"])}</td>'
            f'<td class="text">{_e(record["status"])}</td>'
            f'<td data-value="{100 * record["rte_m"]:.6g}">{100 * record["rte_m"]:.2f}</td>'
            f'<td data-value="{record["rre_deg"]:.6g}">{record["rre_deg"]:.3f}</td>'
            f'<td class="err">{_e(error[:200])}</td><td class="cmd">{_e(show_command(run, int(record["idx"])))}</td>'
            f"</tr>")
    worst = (f'<table class="worst sortable"><thead><tr class="sort"><th>idx</th><th class="text">pair</th>'
             f'<th class="text">status</th><th>RTE (cm)</th><th>RRE (deg)</th><th class="text">error</th>'
             f'<th class="text">draw it</th></tr></thead><tbody>{"".join(rows)}</tbody></table>')
    return (f'<div class="run" id="run-{_e(run.run_id)}"><h3>{_e(run.row)} on {_e(run.split_group)}</h3>'
            f'<dl class="prov">{dl}</dl><h4>{min(WORST_PAIRS, len(run.pairs))} worst pairs of {len(run.pairs)}</h4>'
            f'<p class="note">Ranked by how far past the recall thresholds they are: max(RTE / '
            f'{thresholds.trans_m:g} m, RRE / {thresholds.rot_deg:g} deg).</p>'
            f'<div class="scroll">{worst}</div></div>')


def build_html(runs: list[Run], thresholds: Thresholds, published: list | None = None, options=None,
               compared=None) -> str:
    """The report page over ``runs`` (already through :func:`~regbench.reports.tables.unique_runs`)."""
    from .cd import cd_figure, critical_differences
    from .export import comparison_notes, pair_count_rows
    from .paired import ReportOptions
    from .tables import comparison

    options = options or ReportOptions()
    compared = compared or comparison(runs, thresholds, options)
    tables = build_tables(runs, thresholds, published, options, compared)
    extra, extra_figs = extra_sections(runs, thresholds, compared=compared)
    cd = critical_differences(compared, thresholds)
    extra_figs = [*extra_figs, *((f"cd_{r.measure}", cd_figure(r)) for r in cd)]
    ecdf = ecdf_figures(runs, thresholds, max_points=ECDF_POINTS)
    notes = published_notes(runs, thresholds, published, compared.protocol_ok)
    counts = PlainTable("pairs", "Pairs compared", " ".join(comparison_notes(compared, options)),
                        ("Split", "Row", "Pairs", "Compared", "Left out"),
                        tuple(tuple(row) for row in pair_count_rows(compared)))
    extra = [counts, *extra]
    toc = [(f"table-{t.spec.name}", t.spec.title) for t in tables]
    toc += [(f"extra-{i}", t.title) for i, t in enumerate(extra)]
    toc += [("figures", "Figures"), ("conventions", "Conventions, ground truth and input"),
            ("runs", "Runs: provenance and worst pairs")]
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<meta name="viewport" content="width=device-width, initial-scale=1">',
             '<link rel="icon" href="data:,">', "<title>regbench report</title>", f"<style>{_CSS}</style></head><body>",
             "<header><h1>regbench report</h1>",
             f'<p class="muted">{len(runs)} runs on {len({r.split_group for r in runs})} splits, recall thresholds '
             f'{_e(thresholds.label())}; written {datetime.now(UTC).isoformat(timespec="seconds")}. '
             f'<span class="hint">Click a column header to sort.</span></p></header>',
             "<nav><ol>" + "".join(f'<li><a href="#{_e(a)}">{_e(t)}</a></li>' for a, t in toc) + "</ol></nav>"]
    parts += [f'<p class="footnote">{_e(note)}</p>' for note in notes]
    parts += [_results_table(table, thresholds, options.ci_style) for table in tables]
    parts += [_plain_table(table, f"extra-{i}") for i, table in enumerate(extra)]
    parts.append('<h2 id="figures">Figures</h2>')
    figures = [(fig, fig.texts[0].get_text() if fig.texts else stem) for stem, fig in extra_figs]
    parts += [_figure(fig, caption, i) for i, (fig, caption) in enumerate(figures)]
    parts.append('<div class="figures">')
    parts += [_figure(fig, fig.axes[0].get_title(), len(figures) + i) for i, (_, fig) in enumerate(ecdf)]
    parts += ['</div><h2 id="conventions">Conventions, ground truth and input</h2><ul>',
              *(f"<li>{_code(sentence)}</li>" for sentence in conventions(thresholds)), "</ul><ul>"]
    descriptions = {run.split_group: run.meta.get("split_description") for run in runs}
    inputs = input_by_split(runs)
    for split, provenance in provenance_by_split(runs).items():
        description = f" — {descriptions[split]}" if descriptions.get(split) else ""
        parts.append(f"<li><code>{_e(split)}</code>: {_e(provenance)}; input: {_e(inputs[split])}"
                     f"{_e(description)}</li>")
    parts.append('</ul><h2 id="runs">Runs: provenance and worst pairs</h2>')
    parts += [_run_section(run, thresholds) for run in runs]
    parts.append(f"<script>{_JS}</script></body></html>")
    return "\n".join(parts) + "\n"


def _code(text: str) -> str:
    """Escaped text with its Markdown `code` spans as <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", _e(text))
