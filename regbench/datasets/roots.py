"""Where datasets live: data-root resolution, the cache folder, and the report ``regbench data check`` prints.

A dataset's root comes from, in this order:

1. ``--data-root DIR`` (``data_root`` here);
2. the environment variable ``REGBENCH_<NAME>_ROOT`` (``REGBENCH_KITTI_ROOT``, ``REGBENCH_BOREAS_ROOT``,
   ``REGBENCH_3DMATCH_ROOT``, ``REGBENCH_GENERIC_ROOT``);
3. the user config file (``$REGBENCH_CONFIG``, else ``$XDG_CONFIG_HOME/regbench/config.toml``, else
   ``~/.config/regbench/config.toml``) with a table ``[data_roots]``, e.g. ``kitti = "/data/kitti/dataset"``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError, DataError
from ..toml_files import check_keys, read_toml

#: The tables of the user config file.
CONFIG_KEYS = ("data_roots",)


def env_var(name: str) -> str:
    """The environment variable naming the root of dataset ``name``."""
    return f"REGBENCH_{name.upper().replace('-', '_')}_ROOT"


def config_path() -> Path:
    explicit = os.environ.get("REGBENCH_CONFIG")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base).expanduser() / "regbench" / "config.toml"


def _config_roots() -> tuple[Path, dict]:
    path = config_path()
    if not path.is_file():
        return path, {}
    raw = read_toml(path, "config file")
    check_keys(raw, CONFIG_KEYS, f"config file {path}")
    roots = raw.get("data_roots", {})
    if not isinstance(roots, dict):
        raise ConfigError(f"config file {path}: [data_roots] must be a table of name = \"folder\"")
    return path, roots


def resolve_root(name: str, data_root: Path | str | None, layout: str) -> tuple[Path, str]:
    """(root folder, where it came from) for dataset ``name``; raises a DataError naming all three ways."""
    if data_root:
        return Path(data_root).expanduser(), "--data-root"
    var = env_var(name)
    if os.environ.get(var):
        return Path(os.environ[var]).expanduser(), f"${var}"
    path, roots = _config_roots()
    if roots.get(name):
        return Path(str(roots[name])).expanduser(), f"{path} [data_roots] {name}"
    raise DataError(f"no {name} data root: pass --data-root DIR, set {var}, or add "
                    f"'[data_roots] {name} = \"DIR\"' to {path}\n{layout}")


def cache_root() -> Path:
    """``$REGBENCH_CACHE``, else ``~/.cache/regbench`` (the simulator's cache lives there too)."""
    return Path(os.environ.get("REGBENCH_CACHE") or Path.home() / ".cache" / "regbench").expanduser()


@dataclass
class CheckReport:
    """What ``regbench data check`` found at a root: one row per sequence and the problems, worst first."""

    dataset: str
    root: Path
    root_source: str
    layout: str
    rows: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems
