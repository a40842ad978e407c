"""A test method that reports the CPUs its worker may run on (and which one it ran on)."""

import os
import time
from dataclasses import dataclass

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


@dataclass(frozen=True)
class AffinityConfig:
    # slow enough that every worker gets a pair: a worker that starts first could otherwise take them all
    sleep_s: float = 0.2


class Affinity(Method):
    name = "test-affinity"
    description = "identity, with the worker's CPU affinity in its facts"
    Config = AffinityConfig

    def register(self, source: np.ndarray, target: np.ndarray) -> Estimate:
        time.sleep(self.config.sleep_s)
        return Estimate(np.eye(4), {"cpus": sorted(os.sched_getaffinity(0))})
