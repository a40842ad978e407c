"""``regbench report``: tables across runs and ECDF plots."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError
from ..metrics.pose_error import DEFAULT_PRESET, THRESHOLD_PRESETS
from ..reports import FORMATS
from .options import plugin_option


@click.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="md", show_default=True,
              help="html: one self-contained page with every table, the figures inline and the run provenance.")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Write the report here (plots go beside it) [default: print; plots into ./report-plots].")
@click.option("--thresholds", type=click.Choice(list(THRESHOLD_PRESETS)), default=DEFAULT_PRESET,
              show_default=True, help="Registration-recall thresholds: 5 deg / 2 m, or MAC's 5 deg / 0.6 m.")
@click.option("--published", multiple=True, metavar="NAME[:TABLE,...]",
              help="Add a paper's published rows beside the measured ones of the same split and convention "
                   "(e.g. posdiffnet_aaai24, or posdiffnet_aaai24:kitti_training); repeatable.")
@click.option("--no-plots", is_flag=True,
              help="Skip the plot files (ECDF, robustness and distance curves; an HTML report never writes them: "
                   "its figures are inline).")
@plugin_option("A Python file defining extra metrics (their report tables); repeatable.")
def report(run_dirs, fmt, out, thresholds, published, no_plots, plugins) -> None:
    """Tables across runs (paper layout), ECDF plots of RTE and RRE, and robustness curves.

    RUN_DIRS are run folders, or folders of run folders (a sweep's output, in the sweep file's order). Rows are
    runs' labels (their methods where they have none); columns are splits.
    """
    from ..metrics.pose_error import THRESHOLD_PRESETS
    from ..recipe import Recipe
    from ..reports import build_report, load_runs, write_plots
    from ..reports.published import published_values

    if fmt == "html" and out is None:
        raise RegbenchError("--format html writes a file: add --out report.html")
    if out is not None:
        from ..runs.places import check_report_target

        check_report_target(out)
    for spec in published:  # a misspelt name is reported before any run is read
        published_values(spec)
    Recipe(plugins=tuple(plugins)).load_plugins()
    runs = load_runs(run_dirs)
    text = build_report(runs, fmt=fmt, thresholds=THRESHOLD_PRESETS[thresholds], published=published)
    if out is None:
        click.echo(text)
        plot_dir = Path("report-plots")
    else:
        from ..files import write_atomically

        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            write_atomically(out, text)
        except OSError as exc:
            raise RegbenchError(f"cannot write the report to {out}: {exc.strerror or exc}") from None
        click.echo(f"report written to {out}", err=True)
        plot_dir = out.parent / f"{out.stem}-plots"
    if not no_plots and fmt != "html":  # the page carries its figures inline
        paths = write_plots(runs, plot_dir, THRESHOLD_PRESETS[thresholds])
        click.echo(f"{len(paths)} plot files written to {plot_dir}/", err=True)
