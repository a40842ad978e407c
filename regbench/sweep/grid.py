"""A sweep file (TOML) -> the grid of cells, each one ``regbench run``: a :class:`~regbench.recipe.Recipe` and how to
execute it (a :class:`~regbench.engine.runner.RunOptions`).

    description = "noise robustness on sim"
    out = "robustness-out"            # the cells' folder, beside this file [default: FILE-out]; --out replaces it
    seeds = [0, 1]                    # an axis of the grid [default: [0]]
    limit = 40                        # pairs per cell [default: all]; --limit N caps it further
    workers = 2                       # local processes per cell [default: 1]; --workers replaces it
    threads = 1                       # per worker (or Ray actor), as run's --threads [default: 1]
    timeout = 600                     # seconds a method may spend on one pair [default: 600]
    data_root = "/data/kitti"         # real datasets, as run's --data-root; --data-root replaces it
    plugins = ["my_baseline.py"]      # as run's --plugin, beside this file
    splits = ["sim", { name = "sim", label = "sim-41", set = { frames = 41 } }]   # set: as run's -s

    [[methods]]
    name = "icp-p2l"
    [[methods]]
    name = "gicp"
    config = { max_iterations = 30 }                          # -o values for every variant
    variants = [{ label = "gicp-0.3", voxel_size = 0.3 }, { label = "gicp-0.5", voxel_size = 0.5 }]

    [perturb.gaussian]                # appended to each split's chain, in file order
    sigma = [0, 0.05, 0.1]            # a list is an axis; a single value is fixed
    on = "both"

    [[exclude]]                       # drop the cells that match every key of a rule
    method = "gicp-0.5"               # a method's name or label; also split, seed, or an axis such as "gaussian.sigma"
    "gaussian.sigma" = [0.1]

The grid is methods (with their variants) x splits x axes x seeds, in that order.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..commandline import shell_line
from ..engine.runner import RunOptions
from ..errors import ConfigError, UnknownNameError
from ..limits import TIMEOUT_S
from ..recipe import Recipe
from ..toml_files import check_keys, read_toml

TOP_KEYS = {"description", "out", "seeds", "limit", "workers", "threads", "timeout", "data_root", "plugins",
            "methods", "splits", "perturb", "exclude"}
METHOD_KEYS = {"name", "label", "config", "variants"}
SPLIT_KEYS = {"name", "label", "set"}
Scalar = (str, int, float, bool)


@dataclass(frozen=True)
class Cell:
    """One point of the grid: a method (variant), a split, one value per axis, a seed; ``opts`` is its run."""

    method: str  # the method's label (its name unless the sweep names a variant)
    split: str  # the split's label
    axes: tuple[tuple[str, Any], ...]  # ("gaussian.sigma", 0.1), ...
    seed: int
    opts: RunOptions = field(compare=False, hash=False)

    @property
    def name(self) -> str:
        values = " ".join(f"{k}={_text(v)}" for k, v in self.axes)
        return " ".join(p for p in (self.method, self.split, values, f"seed={self.seed}") if p)

    def command(self) -> str:
        """The ``regbench run`` command line that computes this cell."""
        o = self.opts
        words = o.recipe.to_argv("run") + (["--limit", str(o.limit)] if o.limit else []) + ["--threads", str(o.threads)]
        return shell_line(words)


@dataclass
class Sweep:
    path: Path
    description: str
    out: Path
    cells: list[Cell]  # frozen cells; the CLI replaces them to record its command line
    workers: int
    threads: int
    timeout_s: float
    excluded: int  # cells dropped by the exclude rules


#: cells a grid may have without --yes: each is planned (its method and split built) before the first one runs
MAX_CELLS = 10_000


def read_sweep(path: Path | str, limit: int | None = None, out: Path | None = None,
               data_root_arg: str | None = None, yes: bool = False) -> Sweep:
    """Parse and validate a sweep file; ``limit`` caps every cell's pairs, ``out`` and ``data_root_arg`` (the
    command line's) replace the file's. Every mistake is one ConfigError line that names the file and the key.
    A grid of more than :data:`MAX_CELLS` cells is counted (from the axes' lengths, before any cell is made)
    and refused unless ``yes``."""
    path = Path(path)
    raw = read_toml(path, "sweep file")
    where = str(path)
    check_keys(raw, TOP_KEYS, where, "key")
    for key in ("methods", "splits"):
        if key not in raw:
            raise ConfigError(f"{where}: no {key} (a sweep needs at least one method and one split)")
    seeds = _list_of(raw.get("seeds", [0]), int, f"{where}: seeds")
    file_limit = _optional_int(raw.get("limit"), f"{where}: limit")
    if limit is not None and limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {limit}")
    cap = min((v for v in (file_limit, limit) if v is not None), default=None)
    workers = _optional_int(raw.get("workers", 1), f"{where}: workers")
    threads = _optional_int(raw.get("threads", 1), f"{where}: threads")
    timeout = TIMEOUT_S.check(raw.get("timeout", 600.0), f"{where}: timeout")
    data_root = raw.get("data_root")
    if data_root is not None and not isinstance(data_root, str):
        raise ConfigError(f"{where}: data_root must be a folder name, got {data_root!r}")
    data_root = str(_beside(path, data_root)) if data_root else None
    if data_root_arg:
        data_root = str(Path(data_root_arg).expanduser().resolve())
    plugins = [str(_beside(path, p)) for p in _list_of(raw.get("plugins", []), str, f"{where}: plugins",
                                                          allow_empty=True)]
    from ..registry import load_plugin_file

    for plugin in plugins:  # their methods and perturbations are names the rest of the file may use
        load_plugin_file(plugin)
    methods = _methods(raw["methods"], where)
    splits = _splits(raw["splits"], path)
    axes, fixed = _perturb(raw.get("perturb", {}), where)
    rules = _rules(raw.get("exclude", []), where, {name for name, _ in axes})
    size = len(methods) * len(splits) * len(seeds) * math.prod(len(vals) for _, vals in axes)
    if size > MAX_CELLS and not yes:
        raise ConfigError(f"{where}: the grid has {size:,} cells (before exclusions), more than {MAX_CELLS:,}: "
                          f"each is planned before the first runs (its method and split built), which takes "
                          f"minutes and memory in proportion; add --yes to go on, or narrow an axis")

    cells, hits = [], [0] * len(rules)
    for (mlabel, mname, overrides), (slabel, sname, sset), values, seed in itertools.product(
            methods, splits, itertools.product(*[vals for _, vals in axes]), seeds):
        point = tuple(zip([name for name, _ in axes], values))
        matched = [k for k, rule in enumerate(rules) if _matches(rule, mname, mlabel, sname, slabel, seed, point)]
        for k in matched:
            hits[k] += 1
        if matched:
            continue
        recipe = Recipe(mname, overrides, sname, sset, seed, tuple(_perturb_specs(fixed, point)), tuple(plugins),
                        data_root, label=mlabel if mlabel != mname else None)
        opts = RunOptions(recipe, limit=cap, workers=workers, threads=threads, timeout_s=float(timeout))
        cells.append(Cell(mlabel, slabel, point, seed, opts))
    for k, n in enumerate(hits):
        if not n:
            raise ConfigError(f"{where}: exclude rule {k + 1} ({_rule_text(rules[k])}) matches no cell of the grid")
    if not cells:
        raise ConfigError(f"{where}: the exclude rules leave no cell")
    labels = [(c.method, c.split, c.axes, c.seed) for c in cells]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{where}: two cells have the same method label, split label, axis values and seed; "
                          f"give the variants distinct labels")
    default_out = path.with_name(f"{path.stem}-out")
    folder = Path(out) if out else (_beside(path, raw["out"]) if "out" in raw else default_out)
    return Sweep(path, str(raw.get("description", "")), folder, cells, workers, threads, float(timeout),
                 excluded=sum(hits))


def _methods(raw: Any, where: str) -> list[tuple[str, str, dict[str, str]]]:
    """(label, name, -o overrides) per method variant."""
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: methods must be a non-empty list of [[methods]] tables")
    out = []
    for k, entry in enumerate(raw):
        at = f"{where}: methods[{k}]"
        if isinstance(entry, str):
            entry = {"name": entry}
        if not isinstance(entry, dict):
            raise ConfigError(f"{at} must be a table with a name, got {entry!r}")
        check_keys(entry, METHOD_KEYS, at, "key")
        name = _name(entry, at)
        base = _table(entry.get("config", {}), f"{at}.config")
        variants = entry.get("variants")
        if variants is None:
            out.append((str(entry.get("label", name)), name, _assignments(base, f"{at}.config")))
            continue
        if "label" in entry:
            raise ConfigError(f"{at}: give each variant its own label instead of the method a label")
        if not isinstance(variants, list) or not variants:
            raise ConfigError(f"{at}.variants must be a non-empty list of tables")
        for j, variant in enumerate(variants):
            vat = f"{at}.variants[{j}]"
            variant = dict(_table(variant, vat))
            label = variant.pop("label", None)
            values = {**base, **variant}
            label = str(label) if label else f"{name}[{','.join(f'{a}={_text(v)}' for a, v in variant.items())}]"
            out.append((label, name, _assignments(values, vat)))
    from ..registry import methods

    for _, name, _ in out:
        try:
            methods.get(name)  # an unknown name is one line with suggestions, before any cell is planned
        except UnknownNameError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return out


def _splits(raw: Any, path: Path) -> list[tuple[str, str, dict[str, str]]]:
    """(label, name or path, -s overrides) per split."""
    where = str(path)
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: splits must be a non-empty list of split names or tables")
    out = []
    for k, entry in enumerate(raw):
        at = f"{where}: splits[{k}]"
        entry = {"name": entry} if isinstance(entry, str) else entry
        if not isinstance(entry, dict):
            raise ConfigError(f"{at} must be a split name or a table, got {entry!r}")
        check_keys(entry, SPLIT_KEYS, at, "key")
        name = _name(entry, at)
        if name.endswith(".toml"):  # a split file of one's own is found beside the sweep file
            name = str(_beside(path, name))
        overrides = _assignments(_table(entry.get("set", {}), f"{at}.set"), f"{at}.set")
        label = str(entry.get("label", Path(name).stem if name.endswith(".toml") else name))
        out.append((label, name, overrides))
    return out


def _perturb(raw: Any, where: str) -> tuple[list[tuple[str, list]], list[tuple[str, dict[str, Any]]]]:
    """The axes (("gaussian.sigma", [values]), ...) and each perturbation's fixed parameters, in file order."""
    from ..registry import perturbations

    raw = _table(raw, f"{where}: perturb")
    axes, fixed = [], []
    for pname, params in raw.items():
        at = f"{where}: perturb.{pname}"
        try:
            perturbations.get(pname)
        except UnknownNameError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        params = _table(params, at)
        if not params:
            raise ConfigError(f"{at} has no parameters (give at least one, e.g. {pname}.PARAM = [values])")
        fixed_params = {}
        for key, value in params.items():
            if isinstance(value, list):
                if not value:
                    raise ConfigError(f"{at}.{key} is an empty axis: give it at least one value")
                for v in value:
                    if not isinstance(v, Scalar):
                        raise ConfigError(f"{at}.{key}: axis values must be numbers or strings, got {v!r}")
                if len(set(map(repr, value))) != len(value):
                    raise ConfigError(f"{at}.{key} lists a value twice: {value!r}")
                axes.append((f"{pname}.{key}", value))
            elif isinstance(value, Scalar):
                fixed_params[key] = value
            else:
                raise ConfigError(f"{at}.{key}: expected a value or a list of values, got {value!r}")
        fixed.append((pname, fixed_params))
    return axes, fixed


def _perturb_specs(fixed: list[tuple[str, dict[str, Any]]], point: tuple[tuple[str, Any], ...]) -> list[str]:
    """``--perturb NAME:k=v,...`` strings of one cell, one per perturbation, in file order."""
    specs = []
    for pname, params in fixed:
        values = {**params, **{axis.split(".", 1)[1]: v for axis, v in point if axis.split(".", 1)[0] == pname}}
        specs.append(f"{pname}:" + ",".join(f"{k}={_text(v)}" for k, v in values.items()))
    return specs


def _rules(raw: Any, where: str, axis_names: set[str]) -> list[dict[str, list]]:
    if not isinstance(raw, list):
        raise ConfigError(f"{where}: exclude must be a list of [[exclude]] tables")
    known = {"method", "split", "seed"} | axis_names
    rules = []
    for k, rule in enumerate(raw):
        at = f"{where}: exclude[{k}]"
        rule = _table(rule, at)
        if not rule:
            raise ConfigError(f"{at} is empty: it would exclude every cell")
        check_keys(rule, known, at, "exclude key (method, split, seed or an axis)")
        rules.append({key: value if isinstance(value, list) else [value] for key, value in rule.items()})
    return rules


def _matches(rule: dict[str, list], mname: str, mlabel: str, sname: str, slabel: str, seed: int,
             point: tuple[tuple[str, Any], ...]) -> bool:
    values = dict(point)
    for key, allowed in rule.items():
        if key == "method":
            ok = mname in allowed or mlabel in allowed
        elif key == "split":
            ok = sname in allowed or slabel in allowed
        elif key == "seed":
            ok = seed in allowed
        else:
            ok = values[key] in allowed
        if not ok:
            return False
    return True


def _rule_text(rule: dict[str, list]) -> str:
    return ", ".join(f"{k} = {v if len(v) > 1 else v[0]!r}" for k, v in rule.items())


def _name(entry: dict, where: str) -> str:
    name = entry.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where} has no name")
    return name


def _table(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} must be a table, got {value!r}")
    return value


def _assignments(values: dict[str, Any], where: str) -> dict[str, str]:
    """Typed TOML values -> the strings ``-o`` / ``-s`` would give (the same run identity either way)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, dict):
            raise ConfigError(f"{where}.{key}: expected a value, got a table")
        out[key] = _text(value)
    return out


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return json.dumps(value)
    return str(value)


def _list_of(value: Any, kind: type, where: str, allow_empty: bool = False) -> list:
    if not isinstance(value, list):
        value = [value]
    if not value and not allow_empty:
        raise ConfigError(f"{where} is empty: give at least one value")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, kind):
            raise ConfigError(f"{where}: expected {kind.__name__} values, got {v!r}")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where} lists a value twice: {value!r}")
    return value


def _optional_int(value: Any, where: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{where} must be an integer >= 1, got {value!r}")
    return value


def _beside(path: Path, name: str) -> Path:
    """A path named in the sweep file, relative to the file's folder."""
    p = Path(name).expanduser()
    return p if p.is_absolute() else path.parent / p
