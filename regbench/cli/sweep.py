"""``regbench sweep FILE``: the grid of a sweep file, one run folder per cell, one progress display, one summary."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import click

from .options import at_least, data_root_option


@click.command()
@click.argument("sweep_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--engine", default="local", show_default=True, metavar="NAME",
              help="local: a process pool, as `regbench run`; ray: a local Ray instance, or a cluster with --address; "
                   "or the name of an engine that a --plugin file or an installed package defines.")
@click.option("--address", default=None, metavar="ADDR",
              help="A running Ray cluster (`auto`: $RAY_ADDRESS or the one started here by `ray start --head`).")
@click.option("--workers", type=int, default=None,
              help="Local processes, or the CPUs of the local Ray instance [default: the sweep file's workers; "
                   "for Ray, every CPU].")
@click.option("--limit", type=int, default=None, help="Cap every cell at its first N pairs.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder of the cells' run folders [default: the file's `out`, else FILE-out beside it].")
@data_root_option("Root folder of a real dataset [default: the file's data_root, $REGBENCH_*_ROOT, the config].")
@click.option("--resume", is_flag=True, help="Continue the cells a killed sweep left half done.")
@click.option("--dry-run", is_flag=True, help="List the cells, their run folders and what is already done (a long "
              "grid streams one line per cell).")
@click.option("--yes", is_flag=True, help="Go on with a grid of more than 10,000 cells (it is counted first).")
@click.option("--only", multiple=True, metavar="KEY=V1,V2",
              help="Run a subset of the grid: KEY is method, split, seed or an axis (gaussian.sigma); repeatable, "
                   "a cell is kept when it has one of the values of every KEY.")
@click.option("--ship-data", is_flag=True,
              help="Ray: the driver reads each pair's scans and ships them to the workers (no shared data disk).")
@click.option("--plugin", "plugins", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A Python file defining a sweep engine (repeatable); the sweep file's own `plugins` hold methods.")
def sweep(sweep_file, engine, address, workers, limit, out, data_root, resume, dry_run, yes, only, ship_data,
          plugins) -> None:
    """Run the grid of SWEEP_FILE (methods x splits x perturbation axes x seeds); finished cells are reused."""
    from ..engine.base import EngineOptions, engines
    from ..registry import load_plugin_file
    from ..sweep.grid import read_sweep
    from ..sweep.only import parse_only, select
    from .sweep_ui import SweepDisplay, print_dry_run, print_sweep_summary

    for plugin in plugins:
        load_plugin_file(plugin)
    engine_class = engines.get(engine)  # an unknown name is refused with the close ones, before any work
    at_least("--workers", workers, 1)
    only = parse_only(only)  # a malformed --only is reported before the file is read
    grid = select(read_sweep(sweep_file, limit=limit, out=out, data_root_arg=data_root, yes=yes), only)
    if dry_run:
        from ..sweep.driver import iter_dry_run

        print_dry_run(grid, iter_dry_run(grid))
        return
    from ..sweep.driver import run_sweep

    runner = engine_class.from_options(EngineOptions(workers, grid.threads, address, ship_data), grid.workers)
    command = ("regbench", *sys.argv[1:])
    grid.cells = [replace(cell, opts=replace(cell.opts, command=command)) for cell in grid.cells]
    with SweepDisplay(grid) as display:
        try:
            outcomes = run_sweep(grid, runner, resume=resume, progress=display)
        except KeyboardInterrupt:
            display.stop()
            click.echo("interrupted: every finished pair is stored; rerun the same command with --resume", err=True)
            sys.exit(130)
    print_sweep_summary(grid, outcomes)
    if any(o.state == "failed" for o in outcomes):
        sys.exit(1)
