"""``regbench list``: methods, splits, perturbations or metrics, with their defaults."""

from __future__ import annotations

import click

from .options import plugin_option


@click.command(name="list")
@click.argument("what", type=click.Choice(["methods", "splits", "perturbations", "metrics"]))
@plugin_option()
def list_(what, plugins) -> None:
    """List methods (with their config defaults), splits, perturbations or metrics."""
    from ..recipe import Recipe
    from .ui import print_listing

    Recipe(plugins=tuple(plugins)).load_plugins()
    print_listing(what)
