"""A corruption suite (``sweeps/corruptions.toml``): corruptions, each at fixed severity levels, as sweep cells.

    description = "..."
    split = "sim"                 # --split replaces it
    reference = "icp-p2l"         # the CE indices' reference method; --reference replaces it
    limit = 20                    # pairs per cell; --limit caps it further
    workers = 2
    seed = 0

    [[corruption]]
    name = "gaussian"             # the corruption's name in the tables
    perturbation = "gaussian"     # a registered perturbation
    fixed = { on = "both" }       # parameters every level shares
    parameter = "sigma"           # the parameter the levels set ...
    levels = [0.02, 0.05, 0.1, 0.25, 0.5]
    # ... or levels = [{ x_m = 0.2, yaw_deg = 3 }, ...]: a table of parameters per level

Unlike a sweep file's grid (a product of every axis), each corruption is applied alone: the cells are, per
method, the clean split and every (corruption, level). Every cell is a ``regbench run`` and runs on the sweep
engines (local or Ray), so a finished cell is reused by ``regbench robustness``, ``regbench sweep`` or ``run``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..engine.runner import RunOptions
from ..errors import ConfigError
from ..recipe import Recipe
from .grid import Cell, Sweep, _text

SUITE_KEYS = {"description", "split", "reference", "limit", "workers", "threads", "timeout", "seed", "corruption",
              "data_root", "out"}
CORRUPTION_KEYS = {"name", "perturbation", "fixed", "parameter", "levels", "why"}
LEVELS = 5
CLEAN = "clean"


@dataclass(frozen=True)
class Corruption:
    name: str
    perturbation: str
    levels: tuple[dict[str, Any], ...]  # every level's full parameter set

    def spec(self, level: int) -> str:
        """The ``--perturb`` text of a level (1-based)."""
        params = self.levels[level - 1]
        return self.perturbation + (":" + ",".join(f"{k}={_text(v)}" for k, v in params.items()) if params else "")


@dataclass
class Suite:
    path: Path
    description: str
    split: str
    reference: str
    corruptions: list[Corruption]
    limit: int | None
    workers: int
    threads: int
    timeout_s: float
    seed: int
    data_root: str | None
    out: Path | None


def read_suite(path: Path | str) -> Suite:
    """Parse and check a suite file: every corruption a registered perturbation with exactly 5 levels whose
    parameters the perturbation accepts. Each mistake is one ConfigError line naming the file and the key."""
    from ..registry import perturbations

    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no suite file {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"suite file {path} is not valid TOML: {exc}") from None
    unknown = set(raw) - SUITE_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(SUITE_KEYS))}")
    corruptions = []
    for i, entry in enumerate(raw.get("corruption", [])):
        where = f"{path}: corruption {i + 1}"
        if not isinstance(entry, dict) or set(entry) - CORRUPTION_KEYS:
            raise ConfigError(f"{where}: keys are {', '.join(sorted(CORRUPTION_KEYS))}")
        name, perturbation = entry.get("name"), entry.get("perturbation", entry.get("name"))
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: needs a name")
        perturbations.get(perturbation)  # an unknown name is one line that lists the known ones
        fixed = dict(entry.get("fixed", {}))
        levels = entry.get("levels")
        if not isinstance(levels, list) or len(levels) != LEVELS:
            raise ConfigError(f"{where} ({name}): needs exactly {LEVELS} levels, got {levels!r}")
        if all(isinstance(v, dict) for v in levels):
            params = tuple({**fixed, **v} for v in levels)
        elif "parameter" in entry and all(isinstance(v, int | float) and not isinstance(v, bool) for v in levels):
            params = tuple({**fixed, entry["parameter"]: v} for v in levels)
        else:
            raise ConfigError(f"{where} ({name}): levels are numbers for `parameter`, or one table per level")
        corruption = Corruption(name, perturbation, params)
        from .. import config as cfg
        from ..errors import RegbenchError

        cls = perturbations.get(perturbation)
        for level, params in enumerate(corruption.levels, 1):  # the options' own checks, now, not in a worker
            try:
                cfg.build(cls.Config, {k: _text(v) for k, v in params.items()}, what=f"{perturbation} parameter")
            except RegbenchError as exc:
                raise ConfigError(f"{where} ({name}) level {level}: {exc}") from None
        corruptions.append(corruption)
    if not corruptions:
        raise ConfigError(f"{path}: no [[corruption]] tables")
    names = [c.name for c in corruptions]
    if len(set(names)) != len(names) or CLEAN in names:
        raise ConfigError(f"{path}: corruption names must be distinct and not {CLEAN!r}")
    return Suite(path, str(raw.get("description", "")), str(raw.get("split", "sim")),
                 str(raw.get("reference", "icp-p2l")), corruptions,
                 raw.get("limit"), int(raw.get("workers", 1)), int(raw.get("threads", 1)),
                 float(raw.get("timeout", 600.0)), int(raw.get("seed", 0)), raw.get("data_root"),
                 path.with_name(raw["out"]) if "out" in raw else None)


def suite_sweep(suite: Suite, methods: list[str], out: Path, limit: int | None = None,
                data_root: str | None = None, split: str | None = None) -> Sweep:
    """The cells of a suite for ``methods``: per method the clean split, then every corruption's levels."""
    cap = min((v for v in (suite.limit, limit) if v is not None), default=None)
    split = split or suite.split
    root = data_root or suite.data_root
    cells = []
    for method in methods:
        points = [(CLEAN, 0, ())] + [(c.name, level, (c.spec(level),)) for c in suite.corruptions
                                     for level in range(1, LEVELS + 1)]
        for name, level, perturb in points:
            recipe = Recipe(method, (), split, (), suite.seed, perturb, (), root)
            opts = RunOptions(recipe, limit=cap, workers=suite.workers, threads=suite.threads,
                              timeout_s=suite.timeout_s)
            cells.append(Cell(method, split, (("corruption", name), ("level", level)), suite.seed, opts))
    return Sweep(suite.path, suite.description, out, cells, suite.workers, suite.threads, suite.timeout_s,
                 excluded=0)
