"""``regbench compare RUN_A RUN_B``: the paired comparison of two runs on their common pairs."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError
from .options import single_threaded_blas


@click.command()
@click.argument("run_a", type=click.Path(path_type=Path))
@click.argument("run_b", type=click.Path(path_type=Path))
@click.option("--thresholds", default="geotransformer", show_default=True, metavar="PRESET|rte=M,rre=DEG",
              help="Recall thresholds: geotransformer, mac, consecutive, or rte=0.3,rre=2.")
@click.option("--ci", type=float, default=0.95, show_default=True, help="Confidence level of the intervals.")
@click.option("--no-ci", is_flag=True, help="No intervals (the tests stay).")
@click.option("--resamples", type=int, default=1000, show_default=True, help="Bootstrap resamples (seeded).")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Write the comparison here (Markdown).")
def compare(run_a, run_b, thresholds, ci, no_ci, resamples, out) -> None:
    """Compare two runs pair by pair: differences with intervals, paired tests, wins / ties / losses, and the
    pairs where they disagree most (each with its `regbench show` command).

    Pairs are matched by seed and pair id; pairs only one run has are dropped (and counted). Runs that share no
    pair are refused.
    """
    single_threaded_blas()
    from ..reports.compare import compare_runs, render
    from ..reports.paired import ReportOptions
    from ..reports.tables import load_runs
    from ..reports.thresholds import parse_thresholds

    limits = parse_thresholds(thresholds)
    options = ReportOptions(ci=None if no_ci else ci, resamples=resamples)
    runs = []
    for path in (run_a, run_b):
        loaded = load_runs([path])
        if len(loaded) != 1:
            raise RegbenchError(f"{path} holds {len(loaded)} runs; compare takes two run folders")
        runs.append(loaded[0])
    if runs[0].run_id == runs[1].run_id and run_a.resolve() == run_b.resolve():
        raise RegbenchError("compare needs two different runs")
    text = render(compare_runs(runs[0], runs[1], limits, options))
    if out is None:
        click.echo(text, nl=False)
        return
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise RegbenchError(f"cannot write the comparison to {out}: {exc.strerror or exc}") from None
    click.echo(f"comparison written to {out}", err=True)
