"""``regbench sweep FILE --only KEY=V1,V2``: a subset of a sweep's grid chosen on the command line.

KEY is ``method`` (a method's name or a variant's label), ``split`` (name or label), ``seed`` or an axis of the
file (``gaussian.sigma``); a cell is kept when, for every KEY given, its value is one of the listed ones. Numbers
match by value (``0`` is ``0.0``). A value that matches no cell of the grid is an error naming the values there.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ..config import parse_assignments
from ..errors import ConfigError
from .grid import Cell, Sweep, _text


def parse_only(items: tuple[str, ...] | list[str]) -> dict[str, list[str]]:
    """``("method=icp,gicp", "seed=0")`` -> ``{"method": ["icp", "gicp"], "seed": ["0"]}`` (a repeated key adds)."""
    out: dict[str, list[str]] = {}
    for item in items:
        key, value = next(iter(parse_assignments([item], "--only").items()))
        values = [v.strip() for v in value.split(",") if v.strip()]
        if not values:
            raise ConfigError(f"--only {item}: no value after '='")
        out.setdefault(key, []).extend(values)
    return out


def _values(cell: Cell, key: str) -> list[Any]:
    """What a cell has for KEY (a method and a split match by name or label)."""
    if key == "method":
        return [cell.method, cell.opts.recipe.method]
    if key == "split":
        return [cell.split, cell.opts.recipe.split]
    if key == "seed":
        return [cell.seed]
    return [dict(cell.axes)[key]]


def _same(value: Any, wanted: str) -> bool:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        try:
            return float(wanted) == float(value)
        except ValueError:
            return False
    return _text(value) == wanted or str(value) == wanted


def select(sweep: Sweep, only: dict[str, list[str]]) -> Sweep:
    """The sweep with only the cells that ``only`` keeps."""
    if not only:
        return sweep
    axes = {name for cell in sweep.cells for name, _ in cell.axes}
    known = ["method", "split", "seed", *sorted(axes)]
    for key, wanted in only.items():
        if key not in known:
            raise ConfigError(f"--only {key}=...: {sweep.path} has no {key!r}; choose from {', '.join(known)}")
        present = {v for cell in sweep.cells for v in _values(cell, key)}
        for value in wanted:
            if not any(_same(v, value) for v in present):
                shown = ", ".join(sorted({_text(v) for v in present}))
                raise ConfigError(f"--only {key}={value}: no cell of {sweep.path} has it ({key} values: {shown})")
    cells = [cell for cell in sweep.cells
             if all(any(_same(v, w) for v in _values(cell, key) for w in wanted) for key, wanted in only.items())]
    if not cells:
        given = " ".join(f"{key}={','.join(values)}" for key, values in only.items())
        raise ConfigError(f"--only {given}: no cell of {sweep.path} has all of these at once")
    return replace(sweep, cells=cells)
