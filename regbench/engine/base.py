"""The sweep engines' contract and their table: what ``regbench sweep --engine NAME`` builds.

An engine evaluates the pairs of prepared run folders and hands the rows back; it writes nothing (the sweep driver,
:mod:`regbench.sweep.driver`, is the only writer of every cell's store). A third engine is one file: a class with
the members below and a ``name``, listed in :data:`regbench.engine.BUILTINS`, exposed by a package in the
entry-point group ``regbench.engines``, or loaded with ``regbench sweep --plugin FILE.py``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol, runtime_checkable

from ..registry import Registry

if TYPE_CHECKING:
    from ..runs.folder import RunFolder

#: ``("start", folder, None)`` just before a cell's first pair, ``("row", folder, PairResult)`` for each pair,
#: ``("failed", folder, message)`` when a cell cannot go on (its finished rows are kept).
Event = tuple[str, "RunFolder", object]


@dataclass(frozen=True)
class EngineOptions:
    """What ``regbench sweep`` tells every engine: the command line's and the sweep file's settings.

    Attributes:
        workers: processes or CPUs to use (None: the engine's default: the sweep file's, or every CPU).
        threads: threads per pair (the sweep file's ``threads``).
        address: a cluster to join (engines without clusters refuse it).
        ship_data: the driver reads each pair's scans and ships them to the workers (no shared data disk).
    """

    workers: int | None = None
    threads: int = 1
    address: str | None = None
    ship_data: bool = False


@runtime_checkable
class Engine(Protocol):
    """A sweep engine: made from the options, started once, run over the cells' folders, closed once."""

    name: ClassVar[str]

    @classmethod
    def from_options(cls, options: EngineOptions, sweep_workers: int) -> Engine:
        """The engine for these options (``sweep_workers``: the sweep file's ``workers``); refuses options it
        cannot honour with a :class:`~regbench.errors.RegbenchError`."""
        ...

    def start(self) -> None: ...

    def run(self, folders: list[RunFolder]) -> Iterator[Event]: ...

    def close(self) -> None: ...


class EngineRegistry(Registry):
    """Engines are classes with the protocol's members, not subclasses of a base class."""

    def accepts(self, obj: type) -> bool:
        return obj is not Engine and all(callable(getattr(obj, member, None))
                                         for member in ("from_options", "start", "run", "close"))


engines = EngineRegistry("engine", "regbench.engines", "regbench.engine:BUILTINS", "regbench.engine.base:Engine")
