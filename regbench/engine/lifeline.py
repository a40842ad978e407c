"""What a worker process does for itself at start: die with its parent, and cap its memory.

Workers die with the main process however it ends (``kill -9``, SIGTERM, a crash): on Linux the kernel sends them
SIGKILL when it goes (``PR_SET_PDEATHSIG``); elsewhere, and as a fallback, a thread waits for the parent's end. A
pair a worker was busy with is never stored by a dead parent, so killing the worker loses nothing.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import wait

PR_SET_PDEATHSIG = 1
WATCH_INTERVAL_S = 0.5


def die_with_parent(parent_pid: int) -> None:
    """Make this worker end within about a second of the main process (``parent_pid``) ending. A spawned worker is
    the main process's child: the kernel's death signal follows it. A worker forked from the fork server
    (:mod:`regbench.engine.prefork`) is the server's child: its signal follows the server, whose own signal follows the
    main process. (The kernel's signal follows the parent *thread* that started a process: the pool starts workers,
    and the server, from its main thread.) A thread also waits on the main process's end of the pipe the worker
    was started through, which closes when the main process ends: the fallback where there is no death signal."""
    arm_death_signal()
    parent = multiprocessing.parent_process()
    if parent is not None and parent.pid == parent_pid and parent.sentinel is not None:
        if wait([parent.sentinel], 0):  # the main process died before the death signal was armed
            os._exit(1)
        threading.Thread(target=_watch_sentinel, args=(parent.sentinel,), name="regbench-parent-watch",
                         daemon=True).start()
        return
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid,), name="regbench-parent-watch", daemon=True).start()


def arm_death_signal() -> None:
    """Ask the kernel for SIGKILL when this process's parent (thread) ends (Linux; elsewhere nothing)."""
    if sys.platform.startswith("linux"):
        try:
            # the C library is already loaded: CDLL(None) finds prctl in it (find_library would run ldconfig)
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watch thread still works


def _watch_sentinel(sentinel: int) -> None:
    wait([sentinel])  # nothing is ever written there: ready means the main process's end is closed
    os.kill(os.getpid(), signal.SIGKILL)  # not sys.exit: the method may hold the main thread for hours


def _watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCH_INTERVAL_S)
    os.kill(os.getpid(), signal.SIGKILL)  # not sys.exit: the method may hold the main thread for hours


def limit_memory(gb: float | None) -> None:
    """Cap this process's address space at ``gb`` GB beyond what it maps now (its libraries are imported by then),
    so a runaway allocation fails with MemoryError in the method instead of exhausting the machine."""
    if not gb:
        return
    import resource

    extra = int(gb * 2**30)
    limit = _mapped_bytes() + extra
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _mapped_bytes() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0
