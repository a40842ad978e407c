"""Plugins that attack the harness itself: a method that cannot be built, one that asks for far too much memory."""

from dataclasses import dataclass

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


class BrokenInit(Method):
    name = "test-broken-init"
    description = "raises in __init__"

    def __init__(self, config=None, threads=1):
        raise ValueError("cannot find my weights")

    def register(self, source, target):
        return Estimate(np.eye(4), {})


@dataclass(frozen=True)
class HogConfig:
    on_points: int = 3997  # the pair 00/000002-000003 of tests' tiny_kitti
    gb: float = 3.0


class Hog(Method):
    name = "test-hog"
    description = "reserves gb GB of address space on one pair (np.empty: no page is touched)"
    Config = HogConfig

    def register(self, source, target):
        if len(source) == self.config.on_points:
            block = np.empty(int(self.config.gb * 2**30), dtype=np.uint8)
            return Estimate(np.eye(4), {"reserved": int(block.nbytes)})
        return Estimate(np.eye(4), {})
