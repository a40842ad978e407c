"""``regbench data``: check a dataset folder against its expected layout; freeze a split's pairs into a file.

    regbench data check kitti --data-root /data/kitti/dataset
    regbench data pairs --split kitti-10m --out kitti-10m-test.pairs
    regbench run --method icp-p2l --split kitti-10m -s protocol=pair-list -s path=kitti-10m-test.pairs
"""

from __future__ import annotations

import sys
from datetime import UTC
from pathlib import Path

import click

from .options import data_root_option, split_option, split_overrides_option


@click.group()
def data() -> None:
    """Inspect real datasets and freeze pair lists."""


@data.command()
@click.argument("name")
@data_root_option("The dataset's root [default: $REGBENCH_<NAME>_ROOT, then the user config].")
@click.option("--deep", is_flag=True,
              help="Also read every scan as a run would (NaN points, empty or unreadable files): slower.")
@click.option("--split", "split_name", default=None,
              help="Also check that the sequences this split needs are complete (exit code 1 when not).")
@split_overrides_option("Override a parameter of --split (e.g. -s sequences=00).")
def check(name, data_root, deep, split_name, split_opts) -> None:
    """Count the scans and poses of dataset NAME (kitti, boreas, 3dmatch, generic), report mismatches and
    corrupt files, and say what is missing against the expected layout. Exit code 1 when something is wrong;
    sequences with only poses (a partial download) are fine unless --split needs them.
    Without --deep, scans are judged by name and size only."""
    from rich.console import Console
    from rich.table import Table

    from ..datasets.roots import resolve_root
    from ..errors import RegbenchError
    from ..registry import datasets

    cls = datasets.get(name)
    layout = getattr(cls, "layout", "")
    root, source = resolve_root(name, data_root, layout)
    report = cls.check(root, source)
    if report is None:
        raise RegbenchError(f"dataset {name!r} is not read from a folder; there is nothing to check")
    needed = _split_needs(name, split_name, split_opts, report) if split_name else None
    read = None
    if deep:
        from ..datasets.deep_check import read_every_scan

        read = read_every_scan(cls, report)
    out = Console()
    if not out.is_terminal:  # a pipe or a log: do not squeeze the notes into 80 columns
        out = Console(width=140)
    out.print(f"{name} at {report.root} (from {report.root_source})")
    if report.rows:
        table = Table("sequence", "scans", "poses", "scans with a pose", "notes")
        table.columns[0].overflow = "fold"  # a sequence name is never cut short
        for row in report.rows:
            table.add_row(row["sequence"], str(row["scans"]), str(row["poses"]), str(row["paired"]),
                          "; ".join(row["notes"]))
        out.print(table)
    if needed:
        out.print(needed)
    if report.ok:
        out.print("no problems found" + (f" (every scan read: {read})" if read is not None else
                                         " (scans judged by name and size; --deep reads them)"))
        return
    for problem in report.problems:
        click.echo(f"problem: {problem}", err=True)
    click.echo(report.layout, err=True)
    sys.exit(1)


def _split_needs(name: str, split_name: str, split_opts: tuple[str, ...], report) -> str:
    """Whether the sequences ``split_name`` needs are complete in ``report`` (a problem is added when not); the
    line that says so."""
    from ..config import parse_assignments
    from ..errors import RegbenchError
    from ..recipe import Recipe

    split = Recipe(split=split_name, split_overrides=parse_assignments(split_opts, "-s"),
                   data_root=str(report.root)).build_split(poses_only=True)
    if split.dataset.name != name:
        raise RegbenchError(f"split {split.name!r} reads dataset {split.dataset.name!r}, not {name!r}")
    needs = list(split.dataset.sequences())
    broken = {p.split(":", 1)[0] for p in report.problems}
    complete = [r["sequence"] for r in report.rows if r.get("paired") and r["sequence"] not in broken]
    lacking = [seq for seq in needs if seq not in complete]
    if not lacking:
        return f"split {split.name}: its sequences {', '.join(needs)} are complete here"
    hint = f"; run what is there with -s sequences={','.join(complete)}" if complete else ""
    report.problems.append(f"split {split.name} needs sequences {', '.join(needs)}; {', '.join(lacking)} "
                           f"{'has' if len(lacking) == 1 else 'have'} no scans here{hint}")
    return ""


@data.command()
@split_option("Split name or path to a split .toml.", name="split_name")
@split_overrides_option()
@data_root_option("Root folder of the dataset.")
@click.option("--no-refine", is_flag=True, help="Keep the dataset's own ground truth where the split refines it.")
@click.option("--poses-only", is_flag=True,
              help="Form the pairs as on a complete download, even where scans are missing.")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="The pair-list file.")
def pairs(split_name, split_opts, data_root, no_refine, poses_only, out) -> None:
    """Write the pairs of a split (frames, ground truth, provenance) to a pair-list file. Works from poses
    alone; scans are read only where the split refines its ground truth by ICP (unless --no-refine)."""
    import json
    from datetime import datetime
    from importlib.metadata import version

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..config import parse_assignments
    from ..datasets import pairlist
    from ..errors import RegbenchError
    from ..recipe import Recipe

    overrides = parse_assignments(split_opts, "-s")
    if no_refine:
        overrides["gt.refine"] = "none"
    split = Recipe(split=split_name, split_overrides=overrides, data_root=data_root).build_split(poses_only=poses_only)
    split.dataset.prepare()
    with Progress(TextColumn("refining ground truth by ICP"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), transient=True) as bar:
        task = None

        def refining(done: int, total: int) -> None:
            nonlocal task
            if task is None:
                task = bar.add_task("refine", total=total)
            bar.update(task, completed=done)

        entries = split.entries(refining)
    config = {k: v for k, v in split.resolved().items() if k in ("dataset", "protocol", "gt")}
    header = [f"split: {split.name} (version {split.version}){' poses only' if poses_only else ''}",
              f"config: {json.dumps(config, sort_keys=True)}",
              f"written: {datetime.now(UTC).isoformat(timespec='seconds')} by regbench {version('regbench')}"]
    try:
        n = pairlist.write(out, entries, header)
    except OSError as exc:
        raise RegbenchError(f"cannot write {out}: {exc}") from None
    click.echo(f"{n} pairs written to {out} (ground truth: {split.gt_provenance})", err=True)
