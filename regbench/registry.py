"""Names -> plugins: built-ins (imported lazily), entry points and ``--plugin path/to/file.py``.

A built-in is listed as ``"module:attr"`` so that nothing is imported until a name is used. Third-party packages
add methods through the entry-point group ``regbench.methods`` (and ``regbench.perturbations``,
``regbench.datasets``, ``regbench.metrics``); a single file is loaded with :func:`load_plugin_file`, which
registers every :class:`~regbench.methods.Method`, perturbation, dataset or :class:`~regbench.metrics.contract.Metric`
subclass that the file defines with a ``name``.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import sys
from importlib.metadata import entry_points
from pathlib import Path

from .errors import RegbenchError, UnknownNameError


@functools.lru_cache(maxsize=4)
def _entry_points_on(path: tuple[str, ...]):
    """Every installed distribution's entry points, all groups (one read of each distribution's metadata: ~18 ms
    in the development venv, which each registry's kind paid again, in the main process and every worker)."""
    return entry_points()


def group_entry_points(group: str):
    """The entry points of ``group`` in the distributions on ``sys.path`` as it is now (a path that changed, a
    distribution added at run time, is read again)."""
    return _entry_points_on(tuple(sys.path)).select(group=group)


#: Every registry made, in order (the four below, then any a higher layer makes: the sweep engines'); a plugin file
#: is searched for the plugins of each.
_REGISTRIES: list[Registry] = []


class Registry:
    """A name -> class table of one kind of plugin."""

    def __init__(self, kind: str, group: str, builtins_path: str, base_path: str):
        _REGISTRIES.append(self)
        self.kind = kind
        self.group = group
        self._builtins_path = builtins_path
        self._base_path = base_path
        self._classes: dict[str, type] = {}
        self._entry_points_loaded = False
        self._builtins: dict[str, str] = {}

    @staticmethod
    def _attribute(path: str):
        module, attr = path.split(":")
        return getattr(importlib.import_module(module), attr)

    @property
    def base(self) -> type:
        return self._attribute(self._base_path)

    def accepts(self, obj: type) -> bool:
        """Whether a class found in a plugin file is one of this kind's plugins (a subclass of the base)."""
        base = self.base
        return issubclass(obj, base) and obj is not base

    def _load_entry_points(self) -> None:
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        self._builtins = dict(self._attribute(self._builtins_path))  # the built-ins first: their order is kept
        for ep in group_entry_points(self.group):
            if ep.name not in self._builtins and ep.name not in self._classes:
                self._builtins[ep.name] = ep.value

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(set(self._builtins) | set(self._classes))

    def ordered_names(self) -> list[str]:
        """The built-ins in the order they are declared, then entry points, then classes added at run time."""
        self._load_entry_points()
        return list(dict.fromkeys([*self._builtins, *self._classes]))

    def get(self, name: str) -> type:
        """The class registered as ``name``; an unknown name raises with suggestions."""
        if name in self._classes:
            return self._classes[name]
        self._load_entry_points()
        if name not in self._builtins:
            raise UnknownNameError(self.kind, name, self.names())
        module, _, attr = self._builtins[name].partition(":")
        try:
            cls = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise RegbenchError(f"{self.kind} {name!r} could not be loaded from {self._builtins[name]}: {exc}") from None
        self._classes[name] = cls
        return cls

    def add(self, cls: type, name: str | None = None) -> type:
        """Register ``cls`` (usable as a decorator); a name clash with a different class is an error."""
        name = name or getattr(cls, "name", "")
        if not name:
            raise RegbenchError(f"{cls.__name__} has no name; set the class attribute `name`")
        self._load_entry_points()
        if name in self._builtins:  # silently replacing `icp` would also reuse its run folders and fingerprints
            raise RegbenchError(f"{cls.__name__} takes the name {name!r} of a built-in {self.kind}; give it another")
        existing = self._classes.get(name)
        if existing is not None and existing is not cls and existing.__qualname__ != cls.__qualname__:
            raise RegbenchError(f"{self.kind} {name!r} is already registered by {existing.__module__}.{existing.__qualname__}")
        self._classes[name] = cls
        return cls


# Each kind's built-ins are declared beside its code (``BUILTINS`` in the package), as a plugin package declares
# its own in an entry point; the table is imported when a name of that kind is first asked for.
methods = Registry("method", "regbench.methods", "regbench.methods:BUILTINS", "regbench.methods.base:Method")
perturbations = Registry("perturbation", "regbench.perturbations", "regbench.perturbations:BUILTINS",
                         "regbench.perturbations.base:Perturbation")
datasets = Registry("dataset", "regbench.datasets", "regbench.datasets:BUILTINS", "regbench.datasets.base:Dataset")
metrics = Registry("metric", "regbench.metrics", "regbench.metrics:BUILTINS", "regbench.metrics.contract:Metric")



def load_plugin_file(path: str | Path) -> list[str]:
    """Import a Python file and register the plugins it defines; returns the names it added."""
    path = Path(path).expanduser().resolve()
    if not path.is_file():
        raise RegbenchError(f"plugin file not found: {path}")
    module_name = f"regbench_plugin_{path.stem}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise RegbenchError(f"cannot import plugin file {path} (is it a .py file?)")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001 - a plugin's own bug: report it in one line, with where it happened
        raise RegbenchError(f"plugin {path.name} failed to import: {type(exc).__name__}: {exc}") from None
    added = []
    for registry in list(_REGISTRIES):
        for obj in vars(module).values():
            if isinstance(obj, type) and obj.__module__ == module_name and registry.accepts(obj):
                if getattr(obj, "name", ""):
                    registry.add(obj)
                    added.append(obj.name)
    if not added:
        raise RegbenchError(f"plugin {path.name} defines no Method (or Perturbation, Dataset, Metric, sweep engine) "
                            f"class with a `name`")
    return added
