"""The fork server single-threaded workers are made from: one process per ``regbench`` process that imports the
heavy libraries once (numpy, scipy's rotations, Open3D, the harness), so that each worker is a ``fork`` of it, not
a fresh interpreter that imports them again (about 0.6 s of CPU per worker on the development machine, which two
workers on two cores paid while the main process prepared the run).

Forking is only safe from a process that runs no other thread: a thread that held a lock at the fork leaves it held
for ever in the child (the OpenMP / TBB deadlock that made the pool use ``spawn``). The server is a fresh interpreter
(multiprocessing's ``forkserver``), born with every thread variable at 1 and never running a pair; importing these
libraries with those variables starts no thread (numpy's OpenBLAS starts its pool at import when it may use more
than one thread), and the server checks that it is so after its imports (:mod:`regbench.engine._preloaded`). A worker
refuses to start from a server that ran other threads or imported another copy of regbench, and the pool falls back
to ``spawn`` (:func:`disable`). Workers with ``--threads`` above 1 are always spawned: their libraries must be
loaded with those limits. Open3D's TBB sizes its pool when it first computes, after the fork, from the worker's
CPU mask (``worker.pin_cpus``).

This module imports nothing heavy: ``regbench run`` starts the server before it imports the rest of the harness
(the command line even before click: :func:`start_for_command_line`).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
import threading

PRELOAD = "regbench.engine._preloaded"
#: Set in the server's environment when the server may die with its parent (started from the main thread).
DEATH_SIGNAL_VAR = "REGBENCH_PREFORK_PDEATHSIG"

#: The variables native thread pools read their size from, when their library loads (setting them after is late).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "TBB_NUM_THREADS")

_disabled: str | None = None  # why this process no longer forks its workers (None: it does, where it can)


def usable(threads: int) -> bool:
    """Whether workers of ``threads`` threads are forked from the server (else spawned)."""
    # Linux only: elsewhere the server could not check its threads (and macOS's system libraries are not fork-safe)
    return threads == 1 and _disabled is None and sys.platform.startswith("linux")


def disable(reason: str) -> None:
    """Spawn every later worker of this process (a worker found the server unsafe to fork from)."""
    global _disabled
    _disabled = reason


def fork_problem(parent_regbench: str) -> str | None:
    """In a worker: why the server it was forked from was not safe to fork from, or None (safe, or the worker was
    spawned). ``parent_regbench``: the main process's ``regbench.__file__``."""
    preloaded = sys.modules.get(PRELOAD)
    if preloaded is None:
        return None
    if preloaded.THREADS != 1:
        return f"the fork server ran {preloaded.THREADS} threads after its imports"
    if preloaded.REGBENCH_FILE != parent_regbench:
        return f"the fork server imported {preloaded.REGBENCH_FILE}, not {parent_regbench}"
    return None


def adopt_environment(env: dict[str, str]) -> None:
    """In a forked worker: the environment a spawned worker would have, ``env`` (the main process's when it started
    the worker, thread limits included) and what the server's imports set (Open3D sets TCM_ENABLE), rather than the
    server's own (born with the main process's environment of an earlier moment, and its import path)."""
    preloaded = sys.modules.get(PRELOAD)
    os.environ.clear()
    os.environ.update(env)
    os.environ.update(getattr(preloaded, "SET_BY_IMPORTS", {}))


def context(threads: int):
    """The multiprocessing context a worker of ``threads`` threads is started with."""
    if not usable(threads):
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([PRELOAD])  # not "__main__": the user's script has no business in the server
    return ctx


def start(threads: int = 1) -> None:
    """Start the server now, if workers of ``threads`` threads come from it, without waiting for its imports (the
    first worker's start waits for them). Idempotent; a server that died is started again."""
    if usable(threads):
        context(threads)
        with server_environment():
            from multiprocessing import forkserver

            forkserver.ensure_running()


def start_for_command_line(argv: list[str]) -> None:
    """Start the server for ``regbench run`` from its raw arguments (``sys.argv[1:]``), before the command line is
    parsed or click imported: the server's imports (numpy, Open3D, the harness) are the start of the first pair's
    critical path, so every ms the main process spends before starting it is a ms of the command's. A guess that
    errs on the safe side: a server started for nothing (``--threads 2`` spelt some other way, a bad option) costs
    CPU, never a result, since ``run`` starts it itself (idempotently) from its parsed options, and workers of more
    threads are spawned whatever runs."""
    if argv[:1] != ["run"] or any(arg in ("-h", "--help") for arg in argv):
        return
    threads = "1"
    for k, arg in enumerate(argv):
        if arg == "--threads" and k + 1 < len(argv):
            threads = argv[k + 1]
        elif arg.startswith("--threads="):
            threads = arg.partition("=")[2]
    if threads.strip() == "1":
        start(1)


@contextlib.contextmanager
def environment(changes: dict[str, str]):
    """``os.environ`` with ``changes`` for the block (a child process started in it inherits them)."""
    saved = {var: os.environ.get(var) for var in changes}
    os.environ.update(changes)
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def thread_limits(threads: int) -> dict[str, str]:
    """Every thread variable at ``threads``: a spawned worker must be born with them."""
    return {var: str(threads) for var in THREAD_VARS}


def server_environment():
    """The environment the server must be born with (a worker's start may start it again, if it died): one thread
    per native pool, and this process's import path, so that the server imports the same regbench as this process
    (a pytest run or ``python -m`` from a checkout puts it on ``sys.path`` alone, not in PYTHONPATH)."""
    changes = thread_limits(1)
    changes["PYTHONPATH"] = os.pathsep.join(p or os.getcwd() for p in sys.path)  # the server has our cwd
    if threading.current_thread() is threading.main_thread():
        changes[DEATH_SIGNAL_VAR] = "1"  # the kernel's death signal follows the thread that started the server
    return environment(changes)
