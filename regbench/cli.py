"""The ``regbench`` command line. Heavy imports happen inside the commands so that ``--help`` is instant.

Every :class:`~regbench.errors.RegbenchError` becomes a one-line ``error: ...`` on stderr and exit code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .errors import RegbenchError


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    click.echo(f"warning: {message}", err=True)


# Commands that live in their own modules, imported only when invoked (or listed by --help).
_LAZY_COMMANDS = {
    "data": "regbench.commands.data:data",
    "show": "regbench.commands.show:show",
    "train": "regbench.commands.train:train",
}


class _Group(click.Group):
    """Turns user errors into one line and an exit code, suggests close command names, loads commands lazily."""

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self._available_lazy()))

    def get_command(self, ctx, name):
        command = super().get_command(ctx, name)
        if command is None and name in self._available_lazy():
            import importlib

            module, attr = _LAZY_COMMANDS[name].split(":")
            command = getattr(importlib.import_module(module), attr)
            self.add_command(command, name)
        return command

    @staticmethod
    def _available_lazy() -> list[str]:
        import importlib.util

        return [name for name, target in _LAZY_COMMANDS.items()
                if importlib.util.find_spec(target.split(":")[0]) is not None]

    def invoke(self, ctx):
        import warnings

        warnings.showwarning = _show_warning
        try:
            return super().invoke(ctx)
        except RegbenchError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)

    def resolve_command(self, ctx, args):
        import difflib

        name = args[0] if args else None
        known = self.list_commands(ctx)
        if name and name not in known and not name.startswith("-"):
            close = difflib.get_close_matches(name, known, n=2)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            ctx.fail(f"no such command {name!r}.{hint}")
        return super().resolve_command(ctx, args)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="regbench")
def main() -> None:
    """Benchmark point-cloud registration methods on LiDAR data under perturbations.

    \b
    regbench run --method icp-p2l --split sim --limit 50
    regbench report runs/*
    regbench list methods
    """


def _plugin_option(f):
    return click.option("--plugin", "plugins", multiple=True, type=click.Path(dir_okay=False),
                        help="A Python file defining extra methods (Method subclasses); repeatable.")(f)


@main.command()
@click.option("--method", "-m", required=True, help="Method name (see `regbench list methods`).")
@click.option("--split", required=True, help="Split name or path to a split .toml (see `regbench list splits`).")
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
@click.option("-o", "method_opts", multiple=True, metavar="KEY=VALUE", help="Override a method config value.")
@click.option("-s", "split_opts", multiple=True, metavar="KEY=VALUE", help="Override a split parameter.")
@click.option("--perturb", multiple=True, metavar="NAME:K=V,...",
              help="Add a perturbation after the split's own (repeatable, applied in order).")
@click.option("--data-root", type=click.Path(file_okay=False), default=None, help="Root folder of a real dataset.")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="Weights for a learned method (short for -o checkpoint=PATH) [default: the shipped ones].")
@click.option("--gt-refine", type=click.Choice(["none", "icp"]), default=None,
              help="Ground truth: the dataset's own, or refined by ICP (cached) [default: the split's].")
@click.option("--resume", is_flag=True,
              help="Continue an interrupted run in the same folder; pairs whose worker was killed from outside "
                   "(the machine's failures, not the method's) are evaluated again.")
@click.option("--retry-failed", is_flag=True, help="With --resume: evaluate every failed pair again.")
@click.option("--max-memory", "max_memory_gb", type=float, default=None, metavar="GB",
              help="Memory each worker may allocate beyond its start-up size (address space); a method that "
                   "wants more fails its pair with MemoryError [default: no limit].")
@_plugin_option
def run(method, split, limit, workers, threads, seed, timeout_s, out, method_opts, split_opts, perturb, data_root,
        checkpoint, gt_refine, resume, retry_failed, max_memory_gb, plugins) -> None:
    """Run METHOD over the pairs of SPLIT and store the results in a run folder."""
    from .config import parse_assignments
    from .limits import check_positive, check_seed
    from .runner import RunOptions
    from .runner import run as run_benchmark
    from .ui import RichProgress, print_summary

    if workers < 1:
        raise RegbenchError(f"--workers must be >= 1, got {workers}")
    if threads < 1:
        raise RegbenchError(f"--threads must be >= 1, got {threads}")
    check_seed(seed)
    check_positive(timeout_s, "--timeout")
    check_positive(max_memory_gb, "--max-memory")
    if retry_failed and not resume:
        raise RegbenchError("--retry-failed continues a run: add --resume")
    split_overrides = parse_assignments(split_opts, "-s")
    if gt_refine:
        split_overrides["gt.refine"] = gt_refine
    method_overrides = parse_assignments(method_opts, "-o")
    if checkpoint:
        method_overrides["checkpoint"] = str(Path(checkpoint).expanduser().resolve())
    opts = RunOptions(method=method, split=split, seed=seed, limit=limit, workers=workers, threads=threads,
                      timeout_s=timeout_s, out=out, resume=resume,
                      method_overrides=method_overrides,
                      split_overrides=split_overrides, perturb=list(perturb),
                      plugins=list(plugins), data_root=data_root, command=["regbench", *sys.argv[1:]],
                      retry_failed=retry_failed, max_memory_gb=max_memory_gb)
    with RichProgress(f"{method} on {split}") as progress:
        try:
            result = run_benchmark(opts, progress)
        except KeyboardInterrupt:
            progress.stop()
            click.echo("interrupted: every finished pair is stored; rerun the same command with --resume", err=True)
            sys.exit(130)
    print_summary(result)


@main.command(name="list")
@click.argument("what", type=click.Choice(["methods", "splits", "perturbations"]))
@_plugin_option
def list_(what, plugins) -> None:
    """List methods (with their config defaults), splits or perturbations."""
    from .registry import load_plugin_file
    from .ui import print_listing

    for plugin in plugins:
        load_plugin_file(plugin)
    print_listing(what)


@main.command()
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["md", "csv", "latex"]), default="md", show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Write the report here (plots go beside it) [default: print; plots into ./report-plots].")
@click.option("--thresholds", type=click.Choice(["geotransformer", "mac"]), default="geotransformer",
              show_default=True, help="Registration-recall thresholds: 5 deg / 2 m, or MAC's 5 deg / 0.6 m.")
@click.option("--no-plots", is_flag=True, help="Skip the ECDF plots.")
def report(run_dirs, fmt, out, thresholds, no_plots) -> None:
    """Tables across runs (paper layout) and ECDF plots of RTE and RRE."""
    from .metrics import THRESHOLD_PRESETS
    from .reports import build_report, load_runs, write_plots

    runs = load_runs(run_dirs)
    text = build_report(runs, fmt=fmt, thresholds=THRESHOLD_PRESETS[thresholds])
    if out is None:
        click.echo(text)
        plot_dir = Path("report-plots")
    else:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text)
        except OSError as exc:
            raise RegbenchError(f"cannot write the report to {out}: {exc.strerror or exc}") from None
        click.echo(f"report written to {out}", err=True)
        plot_dir = out.parent / f"{out.stem}-plots"
    if not no_plots:
        paths = write_plots(runs, plot_dir)
        click.echo(f"{len(paths)} plot files written to {plot_dir}/", err=True)


if __name__ == "__main__":
    main()
