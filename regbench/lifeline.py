"""What a worker process does for itself at start: die with its parent, and cap its memory.

Workers die with the main process however it ends (``kill -9``, SIGTERM, a crash): on Linux the kernel sends them
SIGKILL when it goes (``PR_SET_PDEATHSIG``); elsewhere, and as a fallback, a thread watches the parent's PID. A
pair a worker was busy with is never stored by a dead parent, so killing the worker loses nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
WATCH_INTERVAL_S = 0.5


def die_with_parent(parent_pid: int) -> None:
    """Make this process end within about a second of ``parent_pid`` (its parent) ending. (The kernel's signal
    follows the parent *thread* that started this process: the pool starts workers from its main thread.)"""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watch below still works
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(parent_pid,), name="regbench-parent-watch", daemon=True).start()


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
