"""Methods that misbehave on purpose on one pair (by default the pair 00/000002-000003 of tests' tiny_kitti)."""

import ctypes
import time
from dataclasses import dataclass

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method
from regbench.perturbations.base import Perturbation


@dataclass(frozen=True)
class FaultConfig:
    on_points: int = 3997  # the fault strikes on a source of this many points (tests' frame k has 4000 - k)
    sleep_s: float = 0.0       # every pair takes at least this long


class _Faulty(Method):
    Config = FaultConfig

    def register(self, source, target):
        time.sleep(self.config.sleep_s)
        if len(source) == self.config.on_points:
            return self.fault()
        return Estimate(np.eye(4), {})

    def fault(self):
        raise NotImplementedError


class Segfault(_Faulty):
    name = "test-segfault"
    description = "dies with SIGSEGV"

    def fault(self):
        ctypes.string_at(0)


class Hang(_Faulty):
    name = "test-hang"
    description = "sleeps far past any timeout"

    def fault(self):
        time.sleep(600)


class Raise(_Faulty):
    name = "test-raise"
    description = "raises"

    def fault(self):
        raise RuntimeError("solver diverged")


class NonFinite(_Faulty):
    name = "test-nan"
    description = "returns NaN"

    def fault(self):
        return Estimate(np.full((4, 4), np.nan))


class NonRigid(_Faulty):
    name = "test-scale"
    description = "returns a scaled transform"

    def fault(self):
        return Estimate(np.diag([2.0, 2.0, 2.0, 1.0]))


class NoStart(Method):
    name = "test-nostart"
    description = "cannot start in a worker (its warm-up raises)"

    def warm_up(self):
        raise RuntimeError("no device")

    def register(self, source, target):
        return Estimate(np.eye(4), {})


@dataclass(frozen=True)
class SlowLoadParams:
    sleep_s: float = 1.0


class SlowLoad(Perturbation):
    name = "test-slow-load"
    description = "makes reading a pair slow (data loading, not the method's time)"
    Params = SlowLoadParams

    def apply(self, pair, rng):
        time.sleep(self.params.sleep_s)
        return pair
