"""A test method that reports where its worker came from: forked from the fork server, or spawned."""

import os
import sys

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


class Origin(Method):
    name = "test-origin"
    description = "identity, with the worker's parent and what the fork server had imported, if it came from one"

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        preloaded = sys.modules.get("regbench.engine._preloaded")
        return Estimate(np.eye(4), {
            "ppid": os.getppid(), "forked": preloaded is not None,
            "server_threads": getattr(preloaded, "THREADS", None),
            "server_regbench": getattr(preloaded, "REGBENCH_FILE", None),
            "open3d_loaded": "open3d" in sys.modules, "openblas": os.environ.get("OPENBLAS_NUM_THREADS"),
            "pythonpath": os.environ.get("PYTHONPATH"), "probe_var": os.environ.get("REGBENCH_ORIGIN_PROBE"),
            "server_vars": sorted(k for k in os.environ
                                                                              if k.startswith("REGBENCH_PREFORK"))})
