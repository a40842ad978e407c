"""Reports across runs: tables in the paper's layout (Markdown, CSV, LaTeX) and ECDF plots.

    runs = load_runs(["runs/icp-sim", "runs/gicp-sim"])
    print(build_report(runs, fmt="md"))
    write_plots(runs, Path("reports/plots"))

Every number comes from :func:`regbench.metrics.pose_error.summarize` over a run's stored pairs. The submodules import
pandas and matplotlib; this package imports them only when a name is first used, so the CLI starts fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = ["FORMATS", "Run", "load_runs", "build_report", "write_plots"]

#: The report formats (``regbench report --format``).
FORMATS = ("md", "csv", "latex", "html")

_HOMES = {"Run": "tables", "load_runs": "tables", "build_report": "render", "write_plots": "plots"}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f".{_HOMES[name]}", __name__), name)


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
