"""A local process pool that survives its workers: a pair whose worker raises, hangs past the timeout or dies
(a segfault in native code) comes back as a failed row, the worker is replaced, and the run goes on.

Single-threaded workers are forked from a fork server that has imported the heavy libraries once
(:mod:`regbench.engine.prefork`); workers with more threads are spawned (a fresh interpreter each), as every worker was.

``concurrent.futures`` cannot do this: one dead worker breaks the whole executor. Here each worker has its own
pipe; the parent waits on the pipes and the process sentinels together, with the nearest deadline as timeout.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Iterable, Iterator
from multiprocessing.connection import wait

import numpy as np

from ..errors import DataWarning, RegbenchError
from ..recipe import Recipe
from ..runs.failures import MACHINE, METHOD, kind_of_exit
from ..runs.store import PairResult
from . import prefork
from .lifeline import die_with_parent, limit_memory
from .worker import PairEvaluator, pin_cpus, score_failure

STARTUP_TIMEOUT_S = 300.0
MAX_RESTARTS = 3


def _child(conn, recipe: Recipe, threads: int, parent_pid: int, max_memory_gb: float | None, slot: int = 0,
           parent_regbench: str = "", parent_env: dict[str, str] | None = None) -> None:
    die_with_parent(parent_pid)  # a worker outliving a killed parent would compute for nobody, forever
    if parent_env is not None:  # forked from the fork server
        if (problem := prefork.fork_problem(parent_regbench)) is not None:
            conn.send(("unforkable", problem))  # the pool spawns a worker instead
            return
        prefork.adopt_environment(parent_env)
    # Before any native library starts its thread pool. Offset by the run's PID: with worker k of every run on the
    # k-th share, concurrent runs on one machine all held their first worker to the first CPU.
    pin_cpus(threads, parent_pid + slot)
    # The parent handles Ctrl-C and stops its workers; a worker must not die half-way through a reply.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warnings.simplefilter("ignore", DataWarning)  # the parent has already said it once
    try:
        evaluator = PairEvaluator(recipe, threads)
        limit_memory(max_memory_gb)  # after the imports: the cap is for what the method allocates
    except Exception as exc:  # noqa: BLE001 - reported to the parent as a fatal, one-line error
        conn.send(("fatal", _one_line(exc)))
        return
    try:
        conn.send(("ready", None))
        while (spec := conn.recv()) is not None:
            try:
                row = evaluator.evaluate(spec, on_started=lambda started: conn.send(("started", started)))
            except (EOFError, BrokenPipeError):
                raise
            except Exception as exc:  # noqa: BLE001 - a data error: the run stops with this message
                conn.send(("fatal", _one_line(exc)))
                return
            conn.send(("done", row))
    except (EOFError, BrokenPipeError):  # the parent is gone (killed): nothing left to report to
        return


def _one_line(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, RegbenchError) else f"{type(exc).__name__}: {exc}"


class _Worker:
    def __init__(self, recipe: Recipe, threads: int, max_memory_gb: float | None = None, slot: int = 0,
                 in_background: bool = False):
        self.slot = slot
        ctx = prefork.context(threads)
        self.forked = ctx.get_start_method() == "forkserver"
        self.conn, child_conn = ctx.Pipe()
        # Native thread pools read their size from the environment when their library loads, so a spawned worker
        # must be born with the limits (setting them inside it, after numpy is imported, would be too late); a
        # forked one has them from the server (which its start starts again if it died), and takes this
        # process's environment as a spawned one is born with it.
        env = {**os.environ, **prefork.thread_limits(threads)} if self.forked else None
        self.process = ctx.Process(target=_child, args=(child_conn, recipe, threads, os.getpid(), max_memory_gb,
                                                        slot, sys.modules["regbench"].__file__, env), daemon=True)
        if in_background:  # forked from a running server; os.environ is the main thread's, left untouched
            self.process.start()
        else:
            with prefork.server_environment() if self.forked else prefork.environment(prefork.thread_limits(threads)):
                self.process.start()
        child_conn.close()
        self.ready = False
        self.dead = False
        self.spec = None
        self.started: PairResult | None = None
        self.deadline = time.monotonic() + STARTUP_TIMEOUT_S

    def send(self, spec, timeout_s: float) -> None:
        self.spec, self.started = spec, None
        self.deadline = time.monotonic() + timeout_s
        try:
            self.conn.send(spec)
        except OSError:  # the worker died while idle: its sentinel reports the death, and this pair fails with it
            pass

    def stop(self) -> None:
        """Ask an idle worker to finish (it exits after reading None)."""
        try:
            self.conn.send(None)
        except OSError:
            pass

    def kill(self) -> None:
        self.dead = True
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


def _exit_reason(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"worker process killed by {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"worker process exited with code {code}"


class LocalPool:
    """Evaluate pair specs of ``recipe`` on ``workers`` processes (``threads`` each); yields one
    :class:`~regbench.runs.store.PairResult` per spec, in completion order. The caller checks the counts
    (``workers >= 1``, ``timeout_s > 0``); a ValueError here is a programming error. ``max_memory_gb``: what each
    worker may allocate after its start-up (:func:`regbench.engine.lifeline.limit_memory`)."""

    def __init__(self, recipe: Recipe, threads: int = 1, workers: int = 1, timeout_s: float = 600.0,
                 max_memory_gb: float | None = None):
        if workers < 1 or threads < 1 or not (timeout_s > 0 and math.isfinite(timeout_s)):
            raise ValueError(f"LocalPool needs workers >= 1, threads >= 1, finite timeout_s > 0; got {workers}, "
                             f"{threads}, {timeout_s}")
        self.recipe, self.threads, self.workers, self.timeout_s = recipe, threads, workers, timeout_s
        self.max_memory_gb = max_memory_gb
        self.restarts = 0  # workers replaced after being killed from outside during their start-up
        self.pool: list[_Worker] = []
        self.retired: list[_Worker] = []
        self._forking: threading.Thread | None = None  # forks the workers in the background (start)
        self._forked: list[_Worker] = []  # what it forked, taken by imap (guarded by _lock)
        self._lock = threading.Lock()
        self._closed = False

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        # Killed, not asked to exit: a worker has nothing to flush, and waiting for its clean exit cost ~0.2 s a run.
        with self._lock:  # a worker the background thread forks after this is killed by the thread
            self._closed = True
            forked, self._forked = self._forked, []
        for worker in self.pool + self.retired + forked:
            worker.kill()
        self.pool, self.retired = [], []

    def start(self, at_most: int | None = None, background: bool = False) -> LocalPool:
        """Start the workers now, so that they import their libraries while the caller prepares the data; no
        more than ``at_most`` (the pairs there can be, e.g. ``--limit``). ``background``: where the workers are
        forked from the fork server, start the server here and fork them from a thread, since a fork waits for the
        server's imports: the caller prepares the data meanwhile, and the workers build their method and split."""
        count = self.workers if at_most is None else max(1, min(self.workers, at_most))
        if background and prefork.usable(self.threads):
            # The server is started from this (the main) thread: its death signal follows the thread that starts it.
            prefork.start(self.threads)
            if not self.pool and self._forking is None:
                self._forking = threading.Thread(target=self._fork, args=(count,), name="regbench-fork", daemon=True)
                self._forking.start()
        elif not self.pool:
            self.pool = [self._new_worker(slot) for slot in range(count)]
        return self

    def _fork(self, count: int) -> None:
        """In the background thread: fork ``count`` workers from the running server. Anything wrong (the server
        died and was started again from here, with this process's environment: its workers find it unfit and are
        spawned instead) is met again by :meth:`imap`, which starts whatever is missing from the main thread."""
        for slot in range(count):
            try:
                worker = _Worker(self.recipe, self.threads, self.max_memory_gb, slot, in_background=True)
            except Exception:  # noqa: BLE001 - imap forks the rest itself, and meets the error there
                return
            with self._lock:
                if self._closed:
                    worker.kill()
                    return
                self._forked.append(worker)

    def _take_forked(self, todo: int) -> None:
        """The workers the background thread forked, once it is done; none waited for when nothing is to do."""
        if self._forking is None:
            return
        if todo:
            self._forking.join()
        with self._lock:
            forked, self._forked = self._forked, []
            if not todo:
                self._closed = True  # the thread kills what it forks from now on
        self._forking = None
        self.pool.extend(forked)

    def _new_worker(self, slot: int) -> _Worker:
        return _Worker(self.recipe, self.threads, self.max_memory_gb, slot)

    def imap(self, specs: Iterable) -> Iterator[PairResult]:
        todo = deque(specs)
        self._take_forked(len(todo))
        have = {w.slot for w in self.pool}  # all of them, unless the background thread stopped short
        self.pool += [self._new_worker(slot) for slot in range(min(self.workers, len(todo))) if slot not in have]
        while self.pool:
            for worker in list(self.pool):
                if worker.spec is None and not todo:
                    # Nothing left for it: a worker still starting is not waited for (nor its start-up failure).
                    if worker.ready:
                        worker.stop()
                    else:
                        worker.kill()
                    self.pool.remove(worker)
                    self.retired.append(worker)
                elif worker.ready and worker.spec is None:
                    worker.send(todo.popleft(), self.timeout_s)
            if not self.pool:
                break
            timeout = max(0.0, min(w.deadline for w in self.pool) - time.monotonic())
            ready = wait([w.conn for w in self.pool] + [w.process.sentinel for w in self.pool], timeout)
            for worker in list(self.pool):
                row = self._service(worker, ready)
                if row is not None:
                    if todo and not worker.dead and worker.spec is None:
                        # Hand out the next pair before the caller stores this one, so the worker never waits
                        # on the parent's bookkeeping (SQLite commit, progress bar).
                        worker.send(todo.popleft(), self.timeout_s)
                    yield row
                if worker.dead:
                    self.pool.remove(worker)
                    if todo:
                        self.pool.append(self._new_worker(worker.slot))

    def _service(self, worker: _Worker, ready: list) -> PairResult | None:
        """Read what a worker said, or notice its death or timeout; returns a finished row, if any."""
        if worker.conn in ready:
            try:
                kind, payload = worker.conn.recv()
            except (EOFError, OSError):
                kind, payload = "died", None
            if kind == "ready":
                worker.ready = True
            elif kind == "started":
                # The pair is read and perturbed: the method's own time starts now (data loading is not its cost).
                worker.started = payload
                worker.deadline = time.monotonic() + self.timeout_s
            elif kind == "done":
                worker.spec = None
                return payload
            elif kind == "fatal":
                raise RegbenchError(payload)
            elif kind == "unforkable":
                prefork.disable(payload)  # this worker's replacement, and every later worker, is spawned
                warnings.warn(f"workers are spawned, not forked: {payload}", RuntimeWarning, stacklevel=2)
                worker.kill()
                return None
            if kind != "died":
                return None
        if worker.spec is not None and time.monotonic() > worker.deadline:
            row = self._failed(worker, f"timeout: no result after {self.timeout_s:g} s", METHOD)
            worker.kill()
            return row
        if not worker.ready and time.monotonic() > worker.deadline:
            raise RegbenchError(f"a worker did not start within {STARTUP_TIMEOUT_S:g} s")
        if not worker.process.is_alive() or worker.process.sentinel in ready:
            worker.process.join(5)
            code = worker.process.exitcode
            if not worker.ready:
                if kind_of_exit(code) == MACHINE and self.restarts < MAX_RESTARTS:
                    self.restarts += 1  # killed from outside while importing: not its fault, start another
                    worker.kill()
                    return None
                raise RegbenchError(f"a worker failed to start ({_exit_reason(code)})")
            row = self._failed(worker, _exit_reason(code), kind_of_exit(code)) if worker.spec is not None else None
            worker.kill()
            return row
        return None

    def _failed(self, worker: _Worker, reason: str, kind: str) -> PairResult:
        spec, started = worker.spec, worker.started
        worker.spec = None
        if started is None:  # died while reading the pair: scored at the protocol's ground truth from the identity
            started = PairResult(spec.pair_id, spec.index, np.array(spec.T_gt, dtype=np.float64), np.eye(4), np.eye(4),
                                 "failed", gt_provenance=spec.gt_provenance or None)
        return score_failure(started, reason, kind)
