"""The registry: built-ins load lazily, third-party packages plug in through entry points, plugin files load."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from regbench import registry as registry_module
from regbench.errors import RegbenchError, UnknownNameError
from regbench.registry import Registry, load_plugin_file, methods


def test_entry_points_register_third_party_methods(tmp_path, monkeypatch):
    # A minimal installed distribution: a module plus dist-info with an entry point in our group.
    (tmp_path / "thirdparty_reg.py").write_text(
        "import numpy as np\nfrom regbench.core import Estimate\nfrom regbench.methods import Method\n"
        "class Shift(Method):\n    name = 'shift'\n    description = 'third party'\n"
        "    def register(self, source, target):\n        return Estimate(np.eye(4))\n")
    dist = tmp_path / "thirdparty_reg-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-reg\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[regbench.methods]\nshift = thirdparty_reg:Shift\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry = Registry("method", "regbench.methods", "regbench.methods:BUILTINS", "regbench.methods.base:Method")
    assert "shift" in registry.names()
    assert registry.ordered_names()[-1] == "shift"  # after every built-in, which keep their declared order
    assert registry.get("shift").description == "third party"


def test_the_core_registry_names_no_plugin():
    """The built-ins are declared beside their packages' code, as plugin packages declare theirs."""
    source = (Path(registry_module.__file__)).read_text()
    assert "regbench.methods.open3d_icp" not in source and "PosDiffNet" not in source and "weather" not in source
    assert methods.ordered_names()[:3] == ["identity", "icp", "icp-p2l"]
    from regbench.methods.posdiffnet.config import VARIANTS

    ablations = [n for n in methods.ordered_names() if n.startswith("posdiffnet")]
    assert len(ablations) == len(VARIANTS) and ablations[0] == "posdiffnet"
    for name in ablations:  # every row of the one table is a method whose class says what it changes
        key = "full" if name == "posdiffnet" else name.removeprefix("posdiffnet-")
        assert methods.get(name).description == (VARIANTS[key].description or methods.get("posdiffnet").description)


def test_builtins_are_not_imported_until_used():
    for module in [m for m in sys.modules if m.startswith("regbench.methods.small_gicp")]:
        del sys.modules[module]
    assert "vgicp" in methods.names()
    assert "regbench.methods.small_gicp" not in sys.modules
    assert methods.get("vgicp").name == "vgicp"


def test_unknown_and_broken_plugins_are_clear(tmp_path):
    with pytest.raises(UnknownNameError, match="Did you mean 'kiss-icp'"):
        methods.get("kiss_icp")
    with pytest.raises(RegbenchError, match="plugin file not found"):
        load_plugin_file(tmp_path / "nope.py")
    broken = tmp_path / "broken.py"
    broken.write_text("raise ValueError('boom')\n")
    with pytest.raises(RegbenchError, match="failed to import: ValueError: boom"):
        load_plugin_file(broken)
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(RegbenchError, match="defines no Method"):
        load_plugin_file(empty)


def test_a_plugin_cannot_take_a_builtin_name(tmp_path):
    plugin = tmp_path / "shadow.py"
    plugin.write_text("from regbench.methods import Method\nclass MyIcp(Method):\n    name = 'icp'\n")
    with pytest.raises(RegbenchError, match="takes the name 'icp' of a built-in method"):
        load_plugin_file(plugin)


def test_every_registry_reads_the_installed_entry_points_once(monkeypatch):
    import regbench.registry as registry_module

    calls = []
    real = registry_module.entry_points
    monkeypatch.setattr(registry_module, "entry_points", lambda: calls.append(1) or real())
    registry_module._entry_points_on.cache_clear()
    for registry in registry_module._REGISTRIES:
        registry._entry_points_loaded = False
        registry.names()
    assert len(registry_module._REGISTRIES) > 1 and calls == [1]
    registry_module._entry_points_on.cache_clear()


def test_every_kind_names_its_options_config_and_a_params_plugin_still_reads(tmp_path):
    """Methods, datasets and perturbations all declare their options as ``Config``; a perturbation plugin written
    with the earlier name ``Params`` is read the same way."""
    from regbench.registry import datasets, perturbations

    for registry in (methods, datasets, perturbations):
        for name in registry.names():
            cls = registry.get(name)
            assert "Config" in {k for c in cls.__mro__ for k in vars(c)}, name
    plugin = tmp_path / "older.py"
    plugin.write_text(
        "from dataclasses import dataclass\nfrom regbench.plugin import Perturbation\n"
        "@dataclass(frozen=True)\nclass ShiftParams:\n    dx: float = 1.0\n"
        "class Shift(Perturbation):\n    name = 'shift-x'\n    Params = ShiftParams\n"
        "    def apply(self, pair, rng):\n        return pair\n")
    load_plugin_file(plugin)
    from regbench.perturbations.base import build

    shift = perturbations.get("shift-x")
    assert shift.Config is shift.Params and build("shift-x", {"dx": "2.5"}).params.dx == 2.5
