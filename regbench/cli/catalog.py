"""What ``regbench list`` and ``regbench info`` print: one line per name, or one name's options with their
defaults, types and meanings (read from the config class's docstring)."""

from __future__ import annotations

import dataclasses
import re
from typing import Any

from rich.console import Console
from rich.table import Table

from ..errors import UnknownNameError


def _console() -> Console:
    out = Console()
    # piped into a file or a pager: no terminal width to fit, so do not squeeze
    return out if out.is_terminal else Console(width=140)


def _registry(what: str):
    from ..registry import methods, metrics, perturbations

    return {"methods": methods, "perturbations": perturbations, "metrics": metrics}[what]


def _names(what: str) -> list[str]:
    if what == "splits":
        from ..split import builtin_splits

        return list(builtin_splits())
    registry = _registry(what)
    return registry.ordered_names() if what == "metrics" else registry.names()


def print_listing(what: str) -> None:
    """One line per name: the name and its description (cut to the width; `list KIND NAME` has the rest)."""
    out = _console()
    table = Table(what[:-1], "description", box=None, show_header=False, pad_edge=False)
    names = _names(what)
    table.columns[0].no_wrap = True
    table.columns[0].style = "bold"
    table.columns[0].min_width = max(map(len, names), default=1)  # the name is never cut; the description is
    table.columns[1].no_wrap = True
    table.columns[1].overflow = "ellipsis"
    for name in names:
        try:
            table.add_row(name, _description(what, name))
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not hide the others
            table.add_row(name, f"[red]cannot load: {exc}[/red]")
    out.print(table)
    out.print(f"[dim]{what[:-1]} options: regbench list {what} NAME (or regbench info NAME)[/dim]")


def _description(what: str, name: str) -> str:
    if what == "splits":
        from ..split import read_split_file

        _, raw = read_split_file(name)
        return str(raw.get("description", ""))
    return str(_registry(what).get(name).description)


def find_kinds(name: str) -> list[str]:
    """The kinds (methods, splits, ...) that have an entry called ``name``; none is an error with suggestions."""
    kinds = [what for what in KINDS if name in _names(what)]
    if not kinds:
        raise UnknownNameError("method, split, perturbation or metric", name,
                               [n for what in KINDS for n in _names(what)])
    return kinds


KINDS = ("methods", "splits", "perturbations", "metrics")


def print_details(what: str, name: str) -> None:
    """One name's description and options."""
    out = _console()
    if what == "splits":
        _split_details(out, name)
        return
    cls = _registry(what).get(name)  # an unknown name: one line with suggestions
    out.print(f"[bold]{name}[/bold] ({what[:-1]}): {cls.description}")
    if what == "metrics":
        out.print(f"per-pair columns: {', '.join(cls.columns) or '-'}")
        for spec in cls.tables:
            out.print(f"table {spec.title!r}: {', '.join(f'{c.family} {c.stat}'.strip() for c in spec.columns)}")
        if getattr(cls, "needs_data", False):
            out.print("computed by runs only (it needs the scans or the run's measurements): not by `regbench rescore`")
        return
    config = cls.Config  # every kind names its options Config
    options = option_rows(config)
    if not options:
        out.print("no options")
        return
    how = f"-o {options[0][0]}=VALUE" if what == "methods" else f"--perturb {name}:{options[0][0]}=VALUE"
    table = Table("option", "default", "type", "meaning", title=f"options ({how})", title_justify="left")
    table.columns[0].no_wrap = True
    for row in options:
        table.add_row(*row)
    out.print(table)


def _split_details(out: Console, name: str) -> None:
    from ..split import read_split_file, split_path

    path = split_path(name)  # an unknown name: one line with suggestions
    _, raw = read_split_file(name)
    out.print(f"[bold]{name}[/bold] (split): {raw.get('description', '')}")
    out.print(f"file: {path}  (override a parameter with -s KEY=VALUE, e.g. -s sequences=08)")
    out.print(path.read_text(encoding="utf-8").rstrip(), markup=False, highlight=False)


def option_rows(config: type) -> list[tuple[str, str, str, str]]:
    """(name, default, type, meaning) of each field of a config dataclass (pydantic models: their fields)."""
    from .. import config as cfg

    defaults = cfg.describe(config)
    if dataclasses.is_dataclass(config):
        types = {f.name: f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
                 for f in dataclasses.fields(config)}
    else:
        types = {k: str(getattr(v, "annotation", "")) for k, v in getattr(config, "model_fields", {}).items()}
    docs = option_docs(config, list(defaults))
    return [(k, _shown(v), str(types.get(k, "")), docs.get(k, "")) for k, v in defaults.items()]


def _shown(value: Any) -> str:
    if value is None:
        return "None (from the preset)"
    return repr(value) if isinstance(value, str) else str(value)


def option_docs(config: type, names: list[str]) -> dict[str, str]:
    """Each field's meaning from the docstrings of ``config`` and its bases: ``name: text`` up to the next
    ``other_name:`` (the Google ``Attributes:`` style and the one-paragraph ``a: ...; b: ...`` style)."""
    text = "\n".join(c.__doc__ or "" for c in type.mro(config) if c is not object)
    if not names:
        return {}
    marker = re.compile(r"(?<![\w.])(" + "|".join(map(re.escape, sorted(names, key=len, reverse=True))) + r"):\s")
    found = list(marker.finditer(text))
    out: dict[str, str] = {}
    for k, match in enumerate(found):
        end = found[k + 1].start() if k + 1 < len(found) else len(text)
        meaning = re.split(r"\n\s*\n", text[match.end():end])[0]
        meaning = " ".join(meaning.split()).rstrip(";, ")
        out.setdefault(match.group(1), meaning)
    return out


__all__ = ["KINDS", "find_kinds", "option_docs", "option_rows", "print_details", "print_listing"]
