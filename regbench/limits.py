"""Every number at the door, in one place: finite and in range, or refused in one line (no traceback, no busy loop,
no run aborted half-way). The command-line options, the sweep file's values, every typed config field (``-o``,
``-s``, perturbation parameters, split files: :func:`regbench.config.coerce`) and a plugin's ``model_facts()`` are
checked here.

Seeds are 32-bit: every random stream is ``SeedSequence([seed, crc32(pair id)])``, and a seed outside
[0, 2**32) used to be folded into that range (``--seed 4294967296`` drew what ``--seed 0`` draws). Refusing them
keeps every seed that was ever accepted drawing exactly what it drew before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError, RegbenchError

SEED_MAX = 2**32 - 1
#: the largest integer a config field takes (numpy's int64 and every C library it reaches hold it)
INT_MAX = 2**62


@dataclass(frozen=True)
class Bound:
    """A closed or open interval of accepted values, with the unit and why, for the one-line refusal."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False
    unit: str = ""

    def check(self, value: float | None, flag: str) -> float | None:
        """``value`` when it is a finite number in the interval (None passes: the option was not given)."""
        if value is None:
            return None
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok:
            ok = (value > self.low if self.low_open else value >= self.low) and \
                 (value < self.high if self.high_open else value <= self.high)
        if not ok:
            unit = f" {self.unit}" if self.unit else ""
            raise ConfigError(f"{flag} must be a finite number in {'(' if self.low_open else '['}{self.low:g}, "
                              f"{self.high:g}{')' if self.high_open else ']'}{unit}, got {value!r}")
        return value


WEEK_S = 7 * 24 * 3600.0
#: seconds one pair may take: a week at most (a larger timeout overflows the pool's waits)
TIMEOUT_S = Bound(0.0, WEEK_S, low_open=True, unit="seconds")
#: GB a worker may allocate beyond its start-up size: below 16 MB no method can import, above 1 PB is no limit
MAX_MEMORY_GB = Bound(2**-6, 2**20, unit="GB")
#: half-width of a view, metres
EXTENT_M = Bound(0.0, 1e5, low_open=True, unit="metres")
#: the optimiser: Adam's learning rate, weight decay and the StepLR factor
LEARNING_RATE = Bound(0.0, 10.0, low_open=True)
WEIGHT_DECAY = Bound(0.0, 10.0)
LR_GAMMA = Bound(0.0, 1.0, low_open=True)


def check_seed(seed: int, flag: str = "--seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ConfigError(f"{flag} must be an integer from 0 to {SEED_MAX} (32 bits), got {seed!r}")
    return seed


def check_positive(value: float | None, flag: str) -> float | None:
    """A finite number > 0 (None passes: the option was not given)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{flag} must be > 0 and finite, got {value}")
    return value


def check_field(value: Any, key: str) -> Any:
    """A typed config value (after coercion): floats finite, integers within :data:`INT_MAX`."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key}={value}: must be a finite number")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT_MAX:
        raise ConfigError(f"{key}={value}: must be within +-{INT_MAX:.3g}")
    return value


def check_facts(facts: Any, method: str) -> dict[str, float]:
    """A method's ``model_facts()``: a dict of names to finite numbers (they fill the compute table)."""
    if not isinstance(facts, dict):
        raise RegbenchError(f"method {method!r}: model_facts() must return a dict of numbers, got "
                            f"{type(facts).__name__}")
    for key, value in facts.items():
        if not isinstance(key, str) or isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise RegbenchError(f"method {method!r}: model_facts() must map names to finite numbers, got "
                                f"{key!r}: {value!r}")
    return facts
