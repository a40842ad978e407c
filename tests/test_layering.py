"""The house holds: every import between regbench's rooms runs down the layers of docs/design.md, and no two
modules import each other, however indirectly (lazy imports inside functions count; ``if TYPE_CHECKING:`` blocks,
which never run, do not).

The checker reads the package's source with ``ast``; it is tested on a small made-up package first, so that a
checker that found nothing could not pass for a house that holds.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "regbench"

#: The rooms: each top-level module or subpackage of regbench belongs to one.
ROOMS = {
    "errors": "core", "core": "core", "se3": "core", "config": "core", "limits": "core", "registry": "core",
    "toml_files": "core", "files": "core", "commandline": "core", "resources": "core", "metrics": "metrics", "perturbations": "perturbations", "methods": "methods",
    "datasets": "datasets", "recipe": "recipe", "split": "recipe", "runs": "runs", "reports": "reports",
    "engine": "engine", "train": "train", "sweep": "sweep", "cli": "cli", "plugin": "plugin",
    "analysis": "recipe",  # analyses of data (realism): read datasets, run methods' front ends, like a recipe
}

#: What each room may import, besides itself: the layers of docs/design.md, bottom up.
ALLOWED = {
    "core": set(),
    "metrics": {"core"},
    "perturbations": {"core"},
    "methods": {"core"},
    "datasets": {"core", "perturbations"},
    "recipe": {"core", "metrics", "perturbations", "methods", "datasets"},
    "runs": {"core", "metrics"},
    "reports": {"core", "metrics", "runs"},
    "engine": {"core", "metrics", "perturbations", "methods", "datasets", "recipe", "runs"},
    "train": {"core", "metrics", "perturbations", "methods", "datasets", "recipe", "runs"},
    "sweep": {"core", "metrics", "recipe", "runs", "engine"},
    "cli": {"core", "metrics", "perturbations", "methods", "datasets", "recipe", "runs", "reports", "engine",
            "train", "sweep"},
    "plugin": {"core", "metrics", "perturbations", "methods", "datasets", "runs", "reports"},
}


def _module_name(path: Path, root: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    return ".".join(parts[:-1] if is_package else parts), is_package


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(n) for n in ast.walk(node))
    return skipped


def import_graph(root: Path) -> dict[str, set[str]]:
    """module -> the package's modules it imports (a name imported from a package counts as that submodule
    when it is one; the package's own ``__init__`` counts otherwise)."""
    top = root.name
    sources = {_module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    modules = {name for name, _ in sources}
    graph: dict[str, set[str]] = defaultdict(set)
    for (module, is_package), path in sources.items():
        package = module if is_package else module.rpartition(".")[0]
        tree = ast.parse(path.read_text(), str(path))
        skipped = _type_checking_nodes(tree)
        for node in ast.walk(tree):
            if id(node) in skipped:
                continue
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                target, names = "", [a.name for a in node.names]
            else:
                continue
            for name in names:
                found = name if name in modules else target if target in modules else None
                if found and found != module and found.split(".")[0] == top:
                    graph[module].add(found)
    return graph


def wrong_arrows(graph: dict[str, set[str]], rooms=ROOMS, allowed=ALLOWED) -> list[str]:
    """Every import that leaves its room for one it may not import (or for a module in no room)."""
    bad = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            a, b = rooms.get(module.split(".")[1], None) if "." in module else "core", \
                rooms.get(target.split(".")[1], None) if "." in target else "core"
            if a is None or b is None:
                bad.append(f"{module} -> {target}: a module in no room of the house (add it to ROOMS and to "
                           f"docs/design.md)")
            elif a != b and b not in allowed[a]:
                bad.append(f"{module} ({a}) -> {target} ({b})")
    return bad


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in sorted(set(graph) | {t for ts in graph.values() for t in ts}):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_checker_finds_an_upward_import_and_a_cycle(tmp_path):
    pkg = _write(tmp_path / "regbench", {
        "__init__.py": "",
        "errors.py": "",
        "runs/__init__.py": "",
        "runs/labels.py": "from ..sweep import order\n",          # runs may not import sweep
        "sweep/__init__.py": "",
        "sweep/order.py": "def f():\n    from ..reports.export import g\n",  # lazy, still an arrow
        "reports/__init__.py": "",
        "reports/export.py": "from .html import h\nfrom typing import TYPE_CHECKING\n"
                             "if TYPE_CHECKING:\n    from ..engine import pool\n",
        "reports/html.py": "from . import export\n",
        "engine/__init__.py": "",
        "engine/pool.py": "",
    })
    graph = import_graph(pkg)
    assert graph["regbench.runs.labels"] == {"regbench.sweep.order"}
    assert graph["regbench.sweep.order"] == {"regbench.reports.export"}
    assert "regbench.engine.pool" not in graph["regbench.reports.export"]  # TYPE_CHECKING only
    assert wrong_arrows(graph) == ["regbench.runs.labels (runs) -> regbench.sweep.order (sweep)",
                                   "regbench.sweep.order (sweep) -> regbench.reports.export (reports)"]
    assert cycles(graph) == [["regbench.reports.export", "regbench.reports.html"]]


def test_a_module_in_no_room_is_named():
    graph = {"regbench.attic.thing": {"regbench.errors"}}
    assert wrong_arrows(graph) == ["regbench.attic.thing -> regbench.errors: a module in no room of the house "
                                   "(add it to ROOMS and to docs/design.md)"]


@pytest.fixture(scope="module")
def house():
    return import_graph(PACKAGE)


def test_every_import_runs_down_the_layers(house):
    assert sum(len(t) for t in house.values()) > 300  # the real package was read
    assert wrong_arrows(house) == []


def test_no_module_imports_itself_through_others(house):
    assert cycles(house) == []


def test_every_room_is_a_real_part_of_the_package():
    present = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())}
    assert present <= set(ROOMS), f"unplaced: {sorted(present - set(ROOMS))}"
    assert set(ALLOWED) == set(ROOMS.values())
