"""``regbench run``: a method over the pairs of a split, into a run folder."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ..errors import RegbenchError
from .options import (
    at_least,
    complete_names,
    data_root_option,
    method_overrides_option,
    perturb_option,
    plugin_option,
    split_option,
    split_overrides_option,
)


@click.command()
@click.option("--method", "-m", required=True, help="Method name (see `regbench list methods`).",
              shell_complete=complete_names("methods"))
@split_option()
@click.option("--limit", type=int, default=None, help="Evaluate only the first N pairs.")
@click.option("--workers", type=int, default=1, show_default=True, help="Worker processes.")
@click.option("--threads", type=int, default=1, show_default=True,
              help="CPU threads per worker. Kept apart from --workers on purpose: some methods' results depend "
                   "on their thread count (RANSAC hypotheses, reduction order).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed for perturbations and methods.")
@click.option("--timeout", "timeout_s", type=float, default=600.0, show_default=True,
              help="Seconds a method may spend on one pair before it is marked failed.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run folder [default: runs/METHOD_SPLIT_seedS_HASH].")
@method_overrides_option
@split_overrides_option()
@perturb_option
@data_root_option()
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="Weights for a learned method (short for -o checkpoint=PATH) [default: the shipped ones].")
@click.option("--gt-refine", type=click.Choice(["none", "icp", "fcgf"]), default=None,
              help="Ground truth: the dataset's own, refined by accurate ICP, or by FCGF's exact recipe (both "
                   "cached) [default: the split's].")
@click.option("--resume", is_flag=True,
              help="Continue an interrupted run in the same folder; pairs whose worker was killed from outside "
                   "(the machine's failures, not the method's) are evaluated again.")
@click.option("--retry-failed", is_flag=True, help="With --resume: evaluate every failed pair again.")
@click.option("--max-memory", "max_memory_gb", type=float, default=None, metavar="GB",
              help="Memory each worker may allocate beyond its start-up size (address space); a method that "
                   "wants more fails its pair with MemoryError [default: no limit].")
@click.option("--label", default=None, metavar="NAME",
              help="The run's row name in reports (tells apart runs of one method on one split); not part of the "
                   "run's identity. Change it later with `regbench label`.")
@plugin_option()
def run(method, split, limit, workers, threads, seed, timeout_s, out, method_opts, split_opts, perturb, data_root,
        checkpoint, gt_refine, resume, retry_failed, max_memory_gb, label, plugins) -> None:
    """Run METHOD over the pairs of SPLIT and store the results in a run folder."""
    from ..engine import prefork
    from ..limits import MAX_MEMORY_GB, TIMEOUT_S, check_seed

    at_least("--workers", workers, 1)
    at_least("--threads", threads, 1)
    at_least("--limit", limit, 1)
    check_seed(seed)
    TIMEOUT_S.check(timeout_s, "--timeout")
    MAX_MEMORY_GB.check(max_memory_gb, "--max-memory")
    if retry_failed and not resume:
        raise RegbenchError("--retry-failed continues a run: add --resume")
    prefork.start(threads)  # the workers' libraries load in the fork server while this process imports its own

    from ..config import parse_assignments
    from ..engine.runner import RunOptions
    from ..engine.runner import run as run_benchmark
    from ..recipe import Recipe
    from ..runs.labels import check_label
    from .ui import RichProgress, print_summary

    split_overrides = parse_assignments(split_opts, "-s")
    if gt_refine:
        split_overrides["gt.refine"] = gt_refine
    method_overrides = parse_assignments(method_opts, "-o")
    if checkpoint:
        method_overrides["checkpoint"] = str(Path(checkpoint).expanduser().resolve())
    recipe = Recipe(method, method_overrides, split, split_overrides, seed, tuple(perturb), tuple(plugins),
                    data_root, None if label is None else check_label(label))
    opts = RunOptions(recipe, limit=limit, workers=workers, threads=threads, timeout_s=timeout_s, out=out,
                      resume=resume, retry_failed=retry_failed, max_memory_gb=max_memory_gb,
                      command=("regbench", *sys.argv[1:]))
    with RichProgress(f"{method} on {split}") as progress:
        try:
            result = run_benchmark(opts, progress)
        except KeyboardInterrupt:
            progress.stop()
            click.echo("interrupted: every finished pair is stored; rerun the same command with --resume", err=True)
            sys.exit(130)
    print_summary(result)
