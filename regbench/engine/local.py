"""The local engine: each cell on a :class:`~regbench.engine.pool.LocalPool`, exactly as ``regbench run`` runs it."""

from __future__ import annotations

from collections.abc import Iterator

from ..errors import RegbenchError
from ..runs.folder import RunFolder
from .pool import LocalPool


class LocalEngine:
    """Cells one after the other, each on ``workers`` processes; the next cell's workers start while the current
    cell's last pairs run. Single-threaded workers are forks of one fork server (:mod:`regbench.engine.prefork`) for the
    whole sweep, so a cell's new workers cost a few milliseconds, not an interpreter and its imports each."""

    name = "local"

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise RegbenchError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.pools: list[LocalPool] = []

    @classmethod
    def from_options(cls, options, sweep_workers: int) -> LocalEngine:
        if options.address:
            raise RegbenchError("--address needs --engine ray")
        if options.ship_data:
            raise RegbenchError("--ship-data needs --engine ray (the local engine reads the scans in its workers)")
        from . import prefork

        prefork.start(options.threads)  # the workers' libraries load in the fork server while the cells are prepared
        return cls(options.workers or sweep_workers)

    def start(self) -> None: ...

    def close(self) -> None:
        for pool in self.pools:
            pool.close()
        self.pools = []

    def _pool(self, folder: RunFolder) -> LocalPool:
        opts = folder.plan.opts
        pool = LocalPool(opts.recipe, threads=opts.threads, workers=min(self.workers, len(folder.todo)),
                         timeout_s=opts.timeout_s)
        self.pools.append(pool)
        return pool.start()

    def run(self, folders: list[RunFolder]) -> Iterator[tuple[str, RunFolder, object]]:
        pools = [self._pool(folders[0])] if folders else []
        for k, folder in enumerate(folders):
            pool = pools[k]
            yield "start", folder, None
            try:
                for n, row in enumerate(pool.imap(folder.todo), start=1):
                    if n == len(folder.todo) - self.workers + 1 and k + 1 < len(folders):
                        pools.append(self._pool(folders[k + 1]))  # its last pairs are in the workers now
                    yield "row", folder, row
            except RegbenchError as exc:
                yield "failed", folder, str(exc)
            finally:
                pool.close()
                self.pools.remove(pool)
            if len(pools) == k + 1 and k + 1 < len(folders):  # fewer pairs than workers: no look-ahead was made
                pools.append(self._pool(folders[k + 1]))
