"""A method that takes ``build_s`` seconds to build (as a large model takes to load) and logs the process that
built it, one line per build: what a warm worker must do once per cell, not once per pair."""

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


@dataclass(frozen=True)
class SlowBuildConfig:
    log: str = ""  # a file that gets the pid of each process that built the method
    build_s: float = 0.0


class SlowBuild(Method):
    name = "test-slow-build"
    description = "slow to build, logs each build"
    Config = SlowBuildConfig

    def warm_up(self) -> None:
        time.sleep(self.config.build_s)
        with Path(self.config.log).open("a") as log:
            log.write(f"{os.getpid()}\n")

    def register(self, source, target):
        return Estimate(np.eye(4), {"pid": os.getpid()})
