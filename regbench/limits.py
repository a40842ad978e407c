"""Numbers given on the command line: finite and in range, or refused in one line (no traceback, no busy loop).

Seeds are 32-bit: every random stream is ``SeedSequence([seed, crc32(pair id)])``, and a seed outside
[0, 2**32) used to be folded into that range (``--seed 4294967296`` drew what ``--seed 0`` draws). Refusing them
keeps every seed that was ever accepted drawing exactly what it drew before.
"""

from __future__ import annotations

import math

from .errors import ConfigError

SEED_MAX = 2**32 - 1


def check_seed(seed: int, flag: str = "--seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ConfigError(f"{flag} must be an integer from 0 to {SEED_MAX} (32 bits), got {seed!r}")
    return seed


def check_positive(value: float | None, flag: str) -> float | None:
    """A finite number > 0 (None passes: the option was not given)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{flag} must be > 0 and finite, got {value}")
    return value
