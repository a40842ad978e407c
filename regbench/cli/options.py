"""Options several commands share, declared once. Only click is imported here (``--help`` stays instant)."""

from __future__ import annotations

import click

SPLIT_HELP = "Split name or path to a split .toml (see `regbench list splits`)."


def split_option(help: str = SPLIT_HELP, name: str = "split"):
    return click.option("--split", name, required=True, help=help, shell_complete=complete_names("splits"))


def split_overrides_option(help: str = "Override a split parameter."):
    return click.option("-s", "split_opts", multiple=True, metavar="KEY=VALUE", help=help)


def data_root_option(help: str = "Root folder of a real dataset."):
    return click.option("--data-root", type=click.Path(file_okay=False), default=None, help=help)


def perturb_option(f):
    return click.option("--perturb", multiple=True, metavar="NAME:K=V,...", shell_complete=complete_names("perturbations", ":"),
                        help="Add a perturbation after the split's own (repeatable, applied in order).")(f)


def method_overrides_option(f):
    return click.option("-o", "method_opts", multiple=True, metavar="KEY=VALUE",
                        help="Override a method config value.")(f)


def plugin_option(help: str = "A Python file defining extra methods, datasets, perturbations or metrics "
                                "(subclasses with a `name`); repeatable."):
    return click.option("--plugin", "plugins", multiple=True, type=click.Path(dir_okay=False), help=help)


def at_least(name: str, value: int | float | None, low: int) -> None:
    """The one wording of a count that is too small."""
    from ..errors import RegbenchError

    if value is not None and value < low:
        raise RegbenchError(f"{name} must be >= {low}, got {value}")


def single_threaded_blas() -> None:
    """One BLAS thread for a report's small matrix products (the bootstrap's): OpenBLAS's second thread spins
    more than it helps at these sizes (measured: 12x the CPU time of one thread on a busy machine). Only where
    numpy is not imported yet (the program itself, not a test's CliRunner); an explicit setting is kept."""
    import os
    import sys

    if "numpy" not in sys.modules:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")


def complete_names(kind: str, suffix: str = ""):
    """Shell completion of the names of ``kind`` (methods, splits, perturbations, metrics; plugins not loaded).
    Imports the registry only when the shell asks, so ``--help`` stays instant."""

    def complete(ctx, param, incomplete: str):
        from click.shell_completion import CompletionItem

        if kind == "splits" and ("/" in incomplete or incomplete.endswith(".toml")):
            return [CompletionItem(incomplete, type="file")]  # a split file: the shell completes the path
        if kind == "perturbations" and ":" in incomplete:
            return []  # the parameters after NAME: are free text
        from .catalog import _names

        return [CompletionItem(name + suffix) for name in _names(kind) if name.startswith(incomplete)]

    return complete


def complete_any_name(ctx, param, incomplete: str):
    """Completion of ``regbench list KIND NAME`` (the names of KIND) and ``regbench info NAME`` (all of them)."""
    from .catalog import KINDS

    kinds = [ctx.params["what"]] if ctx.params.get("what") else KINDS
    return [item for kind in kinds for item in complete_names(kind)(ctx, param, incomplete)]
