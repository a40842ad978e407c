"""``regbench report``: tables across runs and ECDF plots."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError
from ..metrics.pose_error import DEFAULT_PRESET
from ..reports import FORMATS
from .options import plugin_option, single_threaded_blas


@click.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="md", show_default=True,
              help="html: one self-contained page with every table, the figures inline and the run provenance.")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Write the report here (plots go beside it) [default: print; plots into ./report-plots].")
@click.option("--thresholds", default=DEFAULT_PRESET, show_default=True, metavar="PRESET|rte=M,rre=DEG",
              help="Registration-recall thresholds: geotransformer (2 m / 5 deg), mac (0.6 m / 5 deg), consecutive "
                   "(0.3 m / 2 deg), or your own, e.g. rte=0.3,rre=2.")
@click.option("--pairs", "pair_mode", type=click.Choice(["common", "all"]), default="common", show_default=True,
              help="Compare the rows of a split on the pairs they all have, or show each on all its pairs (a split "
                   "whose rows then differ in pairs is not ranked).")
@click.option("--ci", type=float, default=0.95, show_default=True,
              help="Confidence level of the bootstrap intervals on every number.")
@click.option("--no-ci", is_flag=True, help="No intervals (the paired tests and their marks stay).")
@click.option("--ci-style", type=click.Choice(["pm", "interval"]), default="pm", show_default=True,
              help="Print an interval as 12.3 ± 1.4 (half its width) or 12.3 [10.9, 13.8].")
@click.option("--resamples", type=int, default=1000, show_default=True, help="Bootstrap resamples (seeded).")
@click.option("--published", multiple=True, metavar="NAME[:TABLE,...]",
              help="Add a paper's published rows beside the measured ones of the same split and convention "
                   "(e.g. posdiffnet_aaai24, or posdiffnet_aaai24:kitti_training); repeatable.")
@click.option("--no-plots", is_flag=True,
              help="Skip the plot files (ECDF, robustness and distance curves; an HTML report never writes them: "
                   "its figures are inline).")
@plugin_option("A Python file defining extra metrics (their report tables); repeatable.")
def report(run_dirs, fmt, out, thresholds, pair_mode, ci, no_ci, ci_style, resamples, published, no_plots,
           plugins) -> None:
    """Tables across runs (paper layout), ECDF plots of RTE and RRE, and robustness curves.

    RUN_DIRS are run folders, or folders of run folders (a sweep's output, in the sweep file's order). Rows are
    runs' labels (their methods where they have none); columns are splits.
    """
    single_threaded_blas()
    from ..recipe import Recipe
    from ..reports import build_report, load_runs, write_plots
    from ..reports.paired import ReportOptions
    from ..reports.published import published_values
    from ..reports.thresholds import parse_thresholds

    limits = parse_thresholds(thresholds)
    options = ReportOptions(pairs=pair_mode, ci=None if no_ci else ci, ci_style=ci_style, resamples=resamples)

    if fmt == "html" and out is None:
        raise RegbenchError("--format html writes a file: add --out report.html")
    if out is not None:
        from ..runs.places import check_report_target

        check_report_target(out)
    for spec in published:  # a misspelt name is reported before any run is read
        published_values(spec)
    Recipe(plugins=tuple(plugins)).load_plugins()
    runs = load_runs(run_dirs)
    text = build_report(runs, fmt=fmt, thresholds=limits, published=published, options=options)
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
        paths = write_plots(runs, plot_dir, limits)
        click.echo(f"{len(paths)} plot files written to {plot_dir}/", err=True)
