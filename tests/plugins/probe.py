"""A method that reports what its worker process looks like (thread limits, loaded modules)."""

import os

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


class Probe(Method):
    name = "test-probe"
    description = "returns the identity and the worker's thread settings"

    def register(self, source, target):
        return Estimate(np.eye(4), {"openblas": os.environ.get("OPENBLAS_NUM_THREADS"), "threads": self.threads})


class GlobalRandom(Method):
    name = "test-random"
    description = "answers a translation drawn from the global random and np.random states"

    def register(self, source, target):
        import random

        T = np.eye(4)
        T[:3, 3] = np.random.normal(size=3) + random.random()
        return Estimate(T, {})
