"""``regbench plot``: the report's figures for some runs, in the format and size asked (as ``evo_res --plot``)."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError
from ..metrics.pose_error import DEFAULT_PRESET, THRESHOLD_PRESETS
from .options import plugin_option


def _size(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        width, height = (float(v) for v in text.lower().split("x"))
    except ValueError:
        raise RegbenchError(f"--size is WIDTHxHEIGHT in inches (e.g. 8x5), got {text!r}") from None
    if not (0 < width <= 50 and 0 < height <= 50):
        raise RegbenchError(f"--size must be between 0 and 50 inches each way, got {text!r}")
    return width, height


@click.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--methods", default=None, metavar="ROW,...",
              help="Only these rows (a run's label, or its method): comma-separated [default: every run].")
@click.option("--errors", type=click.Choice(["rte", "rre", "both"]), default="both", show_default=True,
              help="Which ECDF figures to draw.")
@click.option("--log/--no-log", "log", default=None,
              help="Error axis on a log scale, or linear [default: log where the errors span decades, max / median "
                   "> 20].")
@click.option("--size", default=None, metavar="WxH", help="Figure size in inches, e.g. 8x5 [default: 6.4x4.4].")
@click.option("--format", "fmt", type=click.Choice(["png", "svg", "pdf"]), default="png", show_default=True)
@click.option("--curves/--no-curves", default=True, show_default=True,
              help="Also the robustness and distance curves where the runs make them.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("plots"), show_default=True,
              help="Folder of the figures.")
@click.option("--thresholds", type=click.Choice(list(THRESHOLD_PRESETS)), default=DEFAULT_PRESET,
              show_default=True, help="The recall threshold drawn on the ECDF figures.")
@plugin_option("A Python file defining extra metrics; repeatable.")
def plot(run_dirs, methods, errors, log, size, fmt, curves, out, thresholds, plugins) -> None:
    """ECDF figures of RTE (cm) and RRE (deg) per split, one colour per row in every figure, and the robustness
    and distance curves, for RUN_DIRS (run folders or a sweep's folder)."""
    from ..recipe import Recipe
    from ..reports import load_runs
    from ..reports.curves import extra_sections
    from ..reports.plots import ecdf_figures, save_figures
    from ..reports.tables import unique_runs

    inches = _size(size)
    Recipe(plugins=tuple(plugins)).load_plugins()
    runs = unique_runs(load_runs(run_dirs))
    if methods:
        wanted = [m.strip() for m in methods.split(",") if m.strip()]
        rows = list(dict.fromkeys(run.row for run in runs))
        unknown = [m for m in wanted if not any(m in (run.row, run.method) for run in runs)]
        if unknown:
            raise RegbenchError(f"--methods {','.join(unknown)}: no such row in these runs (rows: {', '.join(rows)})")
        runs = [run for run in runs if run.row in wanted or run.method in wanted]
    preset = THRESHOLD_PRESETS[thresholds]
    figures = ecdf_figures(runs, preset, log=log, size=inches,
                           errors=("rte", "rre") if errors == "both" else (errors,))
    if curves:
        figures += extra_sections(runs, preset)[1]
    if inches is not None:
        for _, fig in figures:
            fig.set_size_inches(*inches)
    for path in save_figures(figures, out, (fmt,)):
        click.echo(str(path))
