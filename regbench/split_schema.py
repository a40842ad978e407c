"""The shape of a split file, checked before anything is built from it.

A typo must not pass silently: ``[[perturbation]]`` for ``[[perturb]]`` would drop the whole perturbation chain
and the "noisy" run would equal the clean one. Unknown top-level keys and wrong types are errors with the close
names suggested; the keys inside each section are checked against that section's parameters when it is built
(``config.build``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import ConfigError, UnknownNameError

SECTIONS = ("dataset", "protocol", "gt", "scans", "input")  # tables (split.py builds each)
TOP_LEVEL = ("description", "version", *SECTIONS, "perturb")


def validate(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    """Return ``raw`` when it has the shape of a split file; else raise a one-line ConfigError naming ``path``."""
    where = f"split file {path}"
    for key in raw:
        if key not in TOP_LEVEL:
            error = UnknownNameError("top-level key", key, TOP_LEVEL)
            raise ConfigError(f"{where}: {error}") from None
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
