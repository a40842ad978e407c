"""``regbench label RUN_DIR NAME``: name a run's row in reports after the fact."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import RegbenchError


@click.command()
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=Path))
@click.argument("name", required=False)
@click.option("--clear", is_flag=True, help="Remove the label: the run's row is its method again.")
def label(run_dir, name, clear) -> None:
    """Label the run in RUN_DIR: NAME becomes its row in every report. The run's identity does not change."""
    from ..runs.labels import set_label

    if clear == (name is not None):
        raise RegbenchError("give a NAME, or --clear to remove the label")
    stored = set_label(run_dir, None if clear else name)
    click.echo(f"{run_dir}: " + (f"labelled {stored!r}" if stored else "label removed"), err=True)
