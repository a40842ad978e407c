"""``regbench rescore``: a metric's columns for the pairs runs already stored, from their stored transforms."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError
from .options import complete_names, plugin_option


@click.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@plugin_option("A Python file defining metrics to compute (every metric it defines, unless --metric); repeatable.")
@click.option("--metric", "names", multiple=True, metavar="NAME", shell_complete=complete_names("metrics"),
              help="A registered metric to compute (a built-in added after the runs, or one of a --plugin's); "
                   "repeatable [default: every metric of the --plugin files].")
def rescore(run_dirs, plugins, names) -> None:
    """Compute metrics for the pairs already stored in RUN_DIRS (run folders, or a sweep's folder of them) from
    their stored transforms, without running the methods again. Pairs that already have a value are kept (an
    interrupted rescore continues); pairs.csv and summary.json are rewritten and the run's metadata records it.
    A metric that needs the pairs' scans is refused."""
    from ..registry import load_plugin_file, metrics
    from ..runs.discovery import expand_run_dirs
    from ..runs.rescore import check_rescorable, rescore_run

    sources: dict[str, str] = {}
    for plugin in plugins:
        for name in load_plugin_file(plugin):
            if name in metrics.names() and issubclass(metrics.get(name), metrics.base):
                sources[name] = str(Path(plugin).expanduser().resolve())
    chosen = list(dict.fromkeys(names)) or list(sources)
    if not chosen:
        raise RegbenchError("name the metrics to compute: --plugin FILE.py (its metrics) or --metric NAME "
                            "(see `regbench list metrics`)")
    selected = [metrics.get(name)() for name in chosen]  # an unknown name is one line with suggestions
    for metric in selected:
        check_rescorable(metric)  # before any folder is touched
    dirs = expand_run_dirs(run_dirs)
    for run_dir in dirs:
        for metric in selected:
            done = rescore_run(run_dir, metric, sources.get(metric.name, "built-in"))
            click.echo(f"{run_dir}: {metric.name}: {done.scored} pairs scored"
                          + (f", {done.kept} already had a value" if done.kept else ""))
    click.echo(f"report with: regbench report {' '.join(str(d) for d in run_dirs)}"
               + "".join(f" --plugin {p}" for p in plugins), err=True)
