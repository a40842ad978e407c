"""``regbench list`` (one line per method, split, perturbation or metric; with a NAME, its options) and
``regbench info NAME`` (whichever kind NAME is)."""

from __future__ import annotations

import click

from .options import complete_any_name, plugin_option

KINDS = ("methods", "splits", "perturbations", "metrics")


@click.command(name="list")
@click.argument("what", type=click.Choice(KINDS))
@click.argument("name", required=False, shell_complete=complete_any_name)
@plugin_option()
def list_(what, name, plugins) -> None:
    """List methods, splits, perturbations or metrics, one line each; with NAME, its options and defaults."""
    from ..recipe import Recipe
    from .catalog import print_details, print_listing

    Recipe(plugins=tuple(plugins)).load_plugins()
    if name is None:
        print_listing(what)
    else:
        print_details(what, name)


@click.command()
@click.argument("name", shell_complete=complete_any_name)
@plugin_option()
def info(name, plugins) -> None:
    """The options of NAME, a method, split, perturbation or metric (what `regbench list KIND NAME` prints)."""
    from ..recipe import Recipe
    from .catalog import find_kinds, print_details

    Recipe(plugins=tuple(plugins)).load_plugins()
    for kind in find_kinds(name):
        print_details(kind, name)
