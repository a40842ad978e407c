"""A recipe: everything that decides a run's numbers (method + config, split + overrides, perturbations, seed, data
root, plugins), frozen, picklable, and the one place that loads plugins, resolves the data root and builds the
method and the split. ``run``, ``train``, ``show`` and the worker processes all start from one; a sweep is a
grid of them. Its :meth:`Recipe.fingerprint` is the run identity (how a run folder is recognised on --resume).

What only decides how a run executes (workers, threads, timeout, output folder) is not part of it; ``label``
names a variant in reports and is not part of the identity either.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from . import config as cfg
from .errors import RegbenchError


def _items(value: Mapping[str, str] | Iterable[tuple[str, str]] | None) -> tuple[tuple[str, str], ...]:
    if value is None:
        return ()
    pairs = value.items() if isinstance(value, Mapping) else value
    return tuple((str(k), str(v)) for k, v in pairs)


@dataclass(frozen=True)
class Recipe:
    """One benchmark cell. Overrides keep their command-line order (a later key wins)."""

    method: str = ""
    method_overrides: tuple[tuple[str, str], ...] = ()
    split: str = ""
    split_overrides: tuple[tuple[str, str], ...] = ()
    seed: int = 0
    perturb: tuple[str, ...] = ()
    plugins: tuple[str, ...] = ()
    data_root: str | None = None
    label: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        # dicts and lists are accepted and frozen; plugin paths are made absolute so that a worker started in
        # another directory (or a sweep cell run later) finds the same files
        object.__setattr__(self, "method_overrides", _items(self.method_overrides))
        object.__setattr__(self, "split_overrides", _items(self.split_overrides))
        object.__setattr__(self, "perturb", tuple(self.perturb))
        object.__setattr__(self, "plugins", tuple(str(Path(p).expanduser().resolve()) for p in self.plugins))
        object.__setattr__(self, "data_root", str(self.data_root) if self.data_root else None)

    def to_argv(self, command: str = "run") -> list[str]:
        """``regbench COMMAND ...``'s words for this recipe (join them with :func:`regbench.commandline.shell_line`);
        the label, which is no part of the recipe's identity, is left out."""
        from .commandline import recipe_words

        return ["regbench", command, *recipe_words(
            method=self.method if command == "run" else None, split=self.split,
            method_overrides=self.method_overrides if command == "run" else (), split_overrides=self.split_overrides,
            perturb=self.perturb, seed=self.seed, data_root=self.data_root, plugins=self.plugins)]

    def with_(self, **changes: Any) -> Recipe:
        """A copy with some fields changed (a sweep's cells)."""
        return replace(self, **changes)

    @property
    def data_path(self) -> Path | None:
        """``--data-root`` as a path, None when not given (each dataset then finds its own root, roots.py)."""
        return Path(self.data_root) if self.data_root else None

    def load_plugins(self) -> None:
        """Import the plugin files so that their methods, datasets, perturbations and metrics can be named."""
        from .registry import load_plugin_file

        for plugin in self.plugins:
            load_plugin_file(plugin)

    def build_method(self, threads: int = 1, overrides: Mapping[str, str] | None = None):
        """The method with its config built from the overrides (errors name the bad key or value)."""
        from .registry import methods

        self.load_plugins()
        cls = methods.get(self.method)
        config = cfg.build(cls.Config, dict(self.method_overrides if overrides is None else overrides),
                           what=f"{self.method} option")
        try:
            return cls(config, threads=threads)
        except RegbenchError:
            raise
        except Exception as exc:  # noqa: BLE001 - a plugin's bug in __init__: one line that names the method
            raise RegbenchError(f"method {self.method!r} failed to start: {type(exc).__name__}: {exc}") from None

    def build_split(self, poses_only: bool = False, split: str | None = None):
        """The resolved :class:`~regbench.split.Split` (``split`` names another split with the same
        overrides and data root, e.g. a validation split)."""
        from .split import Split

        self.load_plugins()
        return Split(split or self.split, dict(self.split_overrides), self.data_path, list(self.perturb),
                     poses_only=poses_only)

    def fingerprint(self, method, split) -> tuple[str, dict[str, Any]]:
        """(12 hex digits, identity) of this recipe with its built method and split. The identity is the
        method's resolved config and the resolved split, not the command line: ``-o k=v`` equal to the default
        is the same run. The label is not part of it."""
        identity = {"method": self.method, "method_config": cfg.as_dict(method.config), "split": split.resolved(),
                    "seed": self.seed}
        content = getattr(method, "content_identity", dict)()
        if content:  # absent without a file, so that the identity of every other run is what it was
            identity["method_files_sha256"] = content
        return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12], identity

