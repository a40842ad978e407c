"""ECDF plots of the isotropic errors: per split, one figure for RTE (m) and one for RRE (deg), one curve per method.

matplotlib is imported inside :func:`write_plots` and drawn through the Agg canvas directly, so importing this
module is cheap and the caller's pyplot backend is left alone.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..errors import RegbenchError
from ..metrics.pose_error import DEFAULT_THRESHOLDS, Thresholds
from .tables import Run, unique_runs

# (file tag, pairs column, axis label in the tables' unit, Thresholds attribute, unit, scale from the column)
ERROR_PLOTS = (
    ("rte", "rte_m", "RTE (cm)", "trans_m", "cm", 100.0),
    ("rre", "rre_deg", "RRE (deg)", "rot_deg", "deg", 1.0),
)


def ecdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF of ``values`` (NaNs dropped): the sorted values x (n,) and y = (1, 2, ..., n) / n."""
    x = np.sort(np.asarray(values, dtype=np.float64).reshape(-1))
    x = x[~np.isnan(x)]
    return x, np.arange(1, x.size + 1, dtype=np.float64) / max(x.size, 1)


def _file_stem(split: str, tag: str) -> str:
    return f"ecdf_{re.sub(r'[^A-Za-z0-9._-]+', '_', split)}_{tag}"


def _writing(write, *args, **kwargs) -> None:
    """A file-system call whose failure (a read-only or missing folder) is the user's one-line error."""
    try:
        write(*args, **kwargs)
    except OSError as exc:
        raise RegbenchError(f"cannot write plots: {exc}") from None


def ecdf_figures(runs: Iterable[Run], thresholds: Thresholds | None = DEFAULT_THRESHOLDS,
                 max_points: int | None = None, log: bool | None = None, size: tuple[float, float] | None = None,
                 errors: tuple[str, ...] = ("rte", "rre")) -> list[tuple[str, object]]:
    """The ECDF figures as (file stem, matplotlib Figure): per column group, one for RTE and one for RRE.

    Each figure has one curve per row (label, else method; ``n`` pairs in the legend; the row's colour in every
    figure, :func:`regbench.reports.style.row_colours`) over all pairs of its run (failed pairs at their initial
    guess, as in the tables), in the tables' units (cm, deg), an error axis that is logarithmic where the errors
    span decades (``log=None``: max / median > 20; True / False force it), and a dashed line at the recall threshold
    (``thresholds=None`` leaves it out). ``max_points`` draws each curve through that many evenly spaced quantiles
    at most (an HTML report stays small; the curve looks the same). ``size``: inches; ``errors``: which figures.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, NullFormatter

    from .style import row_colours, spans_decades

    by_split: dict[str, list[Run]] = {}
    runs = unique_runs(runs)
    colours = row_colours(run.row for run in runs)
    for run in runs:
        by_split.setdefault(run.split_group, []).append(run)
    figures = []
    for split, split_runs in by_split.items():
        for tag, column, label, threshold_attr, unit, scale in ERROR_PLOTS:
            if tag not in errors:
                continue
            fig = Figure(figsize=size or (6.4, 4.4))  # fixed margins: a constrained layout doubles the drawing time
            FigureCanvasAgg(fig)
            ax = fig.add_subplot()
            fig.subplots_adjust(left=0.11, right=0.97, bottom=0.12, top=0.93)
            values = {run.run_id: scale * run.pairs[column].to_numpy(dtype=np.float64) for run in split_runs}
            drawn = [*values.values(), [getattr(thresholds, threshold_attr) * scale] if thresholds else []]
            log_axis = spans_decades(np.concatenate(drawn)) if log is None else log  # the threshold is drawn too
            for run in split_runs:
                x, y = ecdf(values[run.run_id])
                n = x.size
                if max_points and n > max_points:
                    keep = np.unique(np.linspace(0, n - 1, max_points).round().astype(int))
                    x, y = x[keep], y[keep]
                if n:
                    ax.step(np.r_[x[0], x], np.r_[0.0, y], where="post", label=f"{run.row} (n={n})",
                            color=colours[run.row])
            if thresholds is not None:
                value = getattr(thresholds, threshold_attr) * scale
                ax.axvline(value, color="grey", linestyle="--", linewidth=1,
                           label=f"recall threshold {value:g} {unit} ({thresholds.name})")
            if log_axis:
                ax.set_xscale("log", nonpositive="clip")
                # plain tick labels (0.1, 1, 10): no mathtext to parse per label
                ax.xaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
                ax.xaxis.set_minor_formatter(NullFormatter())
            else:
                ax.set_xlim(left=0.0)
            ax.set_ylim(0.0, 1.02)
            ax.set_xlabel(label + (", log scale" if log_axis else ""))
            ax.set_ylabel("fraction of pairs with error ≤ x")
            ax.set_title(f"ECDF of {label}, split {split}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(loc="lower right", fontsize="small")
            figures.append((_file_stem(split, tag), fig))
    return figures


_METADATA = {".png": {"Software": None}, ".svg": {"Date": None}, ".pdf": {"CreationDate": None}}


def save_figures(figures: Iterable[tuple[str, object]], out_dir: Path | str,
                 formats: tuple[str, ...] = ("png", "svg")) -> list[Path]:
    """Write each (stem, Figure) as ``stem.png`` and ``stem.svg`` (or ``formats``) under ``out_dir``; returns
    the paths."""
    out_dir = Path(out_dir)
    _writing(out_dir.mkdir, parents=True, exist_ok=True)
    written = []
    for stem, fig in figures:
        safe = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("_")
        for suffix, metadata in ((f".{f}", _METADATA[f".{f}"]) for f in formats):
            path = out_dir / (safe + suffix)  # not with_suffix: split names may hold dots
            _writing(fig.savefig, path, dpi=150, metadata=metadata)
            written.append(path)
    return written


def svg_markup(fig) -> str:
    """A figure as an inline ``<svg>`` element (text kept as text, no XML prolog, no date)."""
    import io

    from matplotlib import rc_context

    buffer = io.StringIO()
    with rc_context({"svg.fonttype": "none"}):
        fig.savefig(buffer, format="svg", metadata={"Date": None})
    text = buffer.getvalue()
    return text[text.index("<svg"):]


def write_plots(runs: Iterable[Run], out_dir: Path | str,
                thresholds: Thresholds | None = DEFAULT_THRESHOLDS, options=None) -> list[Path]:
    """Write the report's figures under ``out_dir`` as PNG and SVG: ``ecdf_<split>_rte`` and ``ecdf_<split>_rre``
    per column group, the robustness and distance curves where the runs make them
    (:func:`regbench.reports.curves.extra_sections`), and the critical-difference diagrams (``cd_rr_pct``,
    ``cd_iso_rte_median_cm``) where at least 3 rows ran 3 column groups. Returns the paths written, PNG before
    SVG.

    Raises:
        RegbenchError: two different runs that would share a row, or a folder that cannot be written.
    """
    from .cd import cd_figure, critical_differences
    from .curves import extra_sections
    from .paired import ReportOptions
    from .tables import comparison

    runs = unique_runs(runs)
    limits = thresholds or DEFAULT_THRESHOLDS
    figures = ecdf_figures(runs, thresholds)
    figures += extra_sections(runs, limits)[1]
    compared = comparison(runs, limits, replace_ci(options or ReportOptions()))
    figures += [(f"cd_{r.measure}", cd_figure(r)) for r in critical_differences(compared, limits)]
    return save_figures(figures, out_dir)


def replace_ci(options):
    """The options without intervals: a figure of average ranks needs none."""
    from dataclasses import replace

    return replace(options, ci=None)
