"""``regbench robustness``: the corruption benchmark (a suite of corruptions at 5 levels) and its indices."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import click

from ..errors import RegbenchError
from .options import at_least, data_root_option

SHIPPED = Path(__file__).resolve().parents[2] / "sweeps" / "corruptions.toml"


@click.command()
@click.option("--methods", required=True, metavar="NAME,...", help="Methods to benchmark, comma-separated.")
@click.option("--suite", "suite_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"The suite file [default: the shipped {SHIPPED.name}].")
@click.option("--split", default=None, help="Run the suite on this split [default: the suite's, sim].")
@click.option("--reference", default=None, help="The CE indices' reference method [default: the suite's, icp-p2l].")
@click.option("--limit", type=int, default=None, help="Cap every cell at its first N pairs.")
@click.option("--workers", type=int, default=None, help="Local processes (or the local Ray instance's CPUs).")
@click.option("--engine", default="local", show_default=True, metavar="NAME",
              help="Run the cells on a process pool (local), on Ray (ray), or another sweep engine, as `regbench "
                   "sweep`.")
@click.option("--address", default=None, metavar="ADDR", help="A running Ray cluster (with --engine ray).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("robustness-out"),
              show_default=True, help="Folder of the cells' run folders, the report and the heatmap.")
@click.option("--thresholds", default="geotransformer", show_default=True, metavar="PRESET|rte=M,rre=DEG",
              help="Recall thresholds of the indices.")
@data_root_option("Root folder of a real dataset (KITTI, ...) for --split.")
def robustness(methods, suite_file, split, reference, limit, workers, engine, address, out, thresholds,
               data_root) -> None:
    """Run every method on the clean split and on each corruption of the suite at its 5 levels (finished cells
    are reused), then write OUT/robustness.md (mCE / mRR per method, CE and RR_c per corruption, every level)
    and the heatmap OUT/robustness_heatmap.png / .svg."""
    import pandas as pd

    from ..reports.curves import curve_numbers
    from ..reports.paired import pair_keys
    from ..reports.plots import save_figures
    from ..reports.robustness import heatmap_figure, robustness_markdown
    from ..reports.tables import load_runs
    from ..reports.thresholds import parse_thresholds
    from ..sweep.driver import run_sweep
    from ..sweep.suite import CLEAN, read_suite, suite_sweep
    from .sweep_ui import SweepDisplay, print_sweep_summary

    at_least("--workers", workers, 1)
    at_least("--limit", limit, 1)
    limits = parse_thresholds(thresholds)
    path = suite_file or SHIPPED
    if suite_file is None and not SHIPPED.is_file():
        raise RegbenchError(f"the shipped suite {SHIPPED} is not here (an installed copy?): give --suite FILE")
    suite = read_suite(path)
    names = [m.strip() for m in methods.split(",") if m.strip()]
    reference = reference or suite.reference
    if reference not in names:
        raise RegbenchError(f"the reference method {reference!r} is not among --methods ({', '.join(names)}): "
                            f"add it, or choose another with --reference")
    spec = suite_sweep(suite, names, out, limit, data_root, split)
    if workers:
        spec.workers = workers
    from ..engine.base import EngineOptions, engines

    runner = engines.get(engine).from_options(EngineOptions(workers, spec.threads, address), spec.workers)
    command = ("regbench", *sys.argv[1:])
    spec.cells = [replace(cell, opts=replace(cell.opts, command=command)) for cell in spec.cells]
    with SweepDisplay(spec) as display:
        outcomes = run_sweep(spec, runner, progress=display)
    print_sweep_summary(spec, outcomes)
    failed = [o for o in outcomes if o.state == "failed"]
    if failed:
        raise RegbenchError(f"{len(failed)} cell(s) failed (first: {failed[0].cell.name}: {failed[0].error}); "
                            f"rerun to retry them")
    levels, clean = [], []
    runs = [load_runs([o.run_dir])[0] for o in outcomes]
    # every cell over the same pairs (a cell finished earlier with more pairs is cut to the common ones)
    common = set.intersection(*(set(pair_keys(run)) for run in runs))
    if not common:
        raise RegbenchError("the suite's cells share no pair (different seeds?): no index can compare them")
    for outcome, run in zip(outcomes, runs):
        axes = dict(outcome.cell.axes)
        numbers = curve_numbers(run.pairs, limits, pd.Index(pair_keys(run)).isin(list(common)))
        row = {"method": outcome.cell.method, "rr": numbers["rr_pct"] / 100,
               "rte_median": numbers["iso_rte_median_cm"] / 100, "rre_median": numbers["iso_rre_median_deg"],
               "pairs": numbers["pairs"]}
        if axes["corruption"] == CLEAN:
            clean.append(row)
        else:
            levels.append({**row, "corruption": axes["corruption"], "level": axes["level"]})
    title = f"Corruption benchmark on {split or suite.split}: {len(suite.corruptions)} corruptions x 5 levels"
    text, per = robustness_markdown(pd.DataFrame(levels), pd.DataFrame(clean), reference, title, limits.label())
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.md").write_text(text, encoding="utf-8")
    save_figures([("robustness_heatmap", heatmap_figure(per))], out)
    click.echo(text.split("\n## CE")[0])
    click.echo(f"report written to {out / 'robustness.md'}, heatmap to {out / 'robustness_heatmap.png'}", err=True)
