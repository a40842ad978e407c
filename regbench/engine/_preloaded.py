"""Imported by the fork server alone (:mod:`regbench.engine.prefork`), once, before it forks any worker: what every
single-threaded worker needs, so that a forked worker starts with it imported. Not for any other process."""

from __future__ import annotations

import os
import sys

from . import lifeline, prefork

if os.environ.pop(prefork.DEATH_SIGNAL_VAR, None):
    lifeline.arm_death_signal()  # a server outliving a killed parent would hold its workers' pipes open
_environment_before = dict(os.environ)

from .worker import skip_open3d_viewer_import  # noqa: E402 - the death signal first

skip_open3d_viewer_import()
try:
    import open3d  # noqa: F401, E402 - about 0.3 s, the most of a worker's start-up
except ImportError:  # an install without it: methods that need it say so
    pass
from .. import recipe, split  # noqa: F401, E402
from ..metrics import builtin, contract, pose_error  # noqa: F401, E402 - what a worker runs
from . import pool  # noqa: F401, E402 - what a worker runs

#: Threads this process runs after its imports; a worker forked from a server with more than one refuses to start.
THREADS = len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else 0
#: What the imports put in the environment; a worker adds it to its parent's (prefork.adopt_environment).
SET_BY_IMPORTS = {k: v for k, v in os.environ.items() if _environment_before.get(k) != v}
#: The regbench this server imported; a worker checks it is its parent's.
REGBENCH_FILE = sys.modules["regbench"].__file__
