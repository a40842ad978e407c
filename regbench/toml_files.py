"""TOML files the user writes (split files, sweep files, the user config): read in one place, with one wording for
every way reading fails, and their keys checked against what is known, with the close names suggested.

The shape of a split file is checked here too, before anything is built from it. A typo must not pass silently: ``[[perturbation]]`` for ``[[perturb]]`` would drop the whole perturbation chain
and the "noisy" run would equal the clean one. Unknown top-level keys and wrong types are errors with the close
names suggested; the keys inside each section are checked against that section's parameters when it is built
(``config.build``).
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import ConfigError, UnknownNameError


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The parsed file, or one ConfigError line naming ``what`` (``split file``, ``sweep file``...) and ``path``."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"no {what} {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte {exc.start}): TOML files are UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def check_keys(table: dict[str, Any], known: Iterable[str], where: str, what: str = "key") -> None:
    """Every key of ``table`` is one of ``known``; else one ConfigError line with the close names."""
    known = tuple(known)
    for key in table:
        if key not in known:
            raise ConfigError(f"{where}: {UnknownNameError(what, key, known)}") from None

SECTIONS = ("dataset", "protocol", "gt", "scans", "input")  # tables (split.py builds each)
TOP_LEVEL = ("description", "version", *SECTIONS, "perturb")


def validate_split(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    """Return ``raw`` when it has the shape of a split file; else raise a one-line ConfigError naming ``path``."""
    where = f"split file {path}"
    check_keys(raw, TOP_LEVEL, where, "top-level key")
    if "description" in raw and not isinstance(raw["description"], str):
        raise ConfigError(f"{where}: description must be a string, got {_kind(raw['description'])}")
    version = raw.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ConfigError(f"{where}: version must be a whole number >= 1, got {version!r}")
    for section in SECTIONS:
        if section in raw and not isinstance(raw[section], dict):
            raise ConfigError(f"{where}: {section} must be a table ([{section}] with key = value lines), "
                              f"got {_kind(raw[section])}")
    if "dataset" not in raw:
        raise ConfigError(f"{where} has no [dataset] section (with name = \"sim\", \"kitti\", ...)")
    for section in ("dataset", "protocol"):
        if section in raw and "name" in raw[section] and not isinstance(raw[section]["name"], str):
            raise ConfigError(f"{where}: [{section}] name must be a string, got {_kind(raw[section]['name'])}")
    perturb = raw.get("perturb", [])
    if not isinstance(perturb, list) or not all(isinstance(p, dict) for p in perturb):
        raise ConfigError(f"{where}: perturb must be an array of tables ([[perturb]] blocks, each with a name), "
                          f"got {_kind(perturb)}")
    for k, step in enumerate(perturb, 1):
        if not isinstance(step.get("name"), str) or not step["name"]:
            raise ConfigError(f"{where}: [[perturb]] number {k} has no name (name = \"gaussian\", ...)")
    return raw


def _kind(value: Any) -> str:
    names = {dict: "a table", list: "an array", str: "a string", bool: "a boolean", int: "an integer",
             float: "a number"}
    return f"{names.get(type(value), type(value).__name__)} ({value!r})"[:120]
