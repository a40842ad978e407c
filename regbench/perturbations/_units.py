"""Physical parameters given with or without a unit: ``visibility=2km``, ``rate=10mm/h``, ``fov_deg=90``.

A parameter annotated :data:`Length`, :data:`Rate` or :data:`Angle` reaches ``__post_init__`` as written (a number,
or a string that may end in a unit); :func:`to_unit` turns it into a float in the field's canonical unit, so that a
wrong unit (``rate=10mm``, ``visibility=50ft``) is a clear error rather than a silent factor of 1000.
"""

from __future__ import annotations

import math
import re
from typing import Any

from ..errors import ConfigError

# A number, or a string holding a number and an optional unit; the canonical units are m, mm/h and degrees.
Length = float | str
Rate = float | str
Angle = float | str

_UNITS: dict[str, dict[str, float]] = {
    "m": {"m": 1.0, "km": 1000.0, "cm": 0.01, "mm": 0.001},
    "mm/h": {"mm/h": 1.0, "mm/hr": 1.0, "cm/h": 10.0, "in/h": 25.4},
    "deg": {"deg": 1.0, "°": 1.0, "rad": 180.0 / math.pi},
}
_NUMBER_AND_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf|nan)\s*(\S*)\s*$",
                              re.IGNORECASE)


def to_unit(value: Any, unit: str, what: str) -> float:
    """``value`` (a number, or a string like ``"2 km"``) as a float in ``unit`` (``m``, ``mm/h`` or ``deg``).

    Raises:
        ConfigError: the value is not a number, is NaN, or carries a unit of another kind.
    """
    if isinstance(value, bool):
        raise ConfigError(f"{what} must be a number in {unit}, got {value!r}")
    if isinstance(value, (int, float)):
        number, given = float(value), ""
    else:
        match = _NUMBER_AND_UNIT.match(str(value))
        if not match:
            raise ConfigError(f"{what} must be a number in {unit} (optionally with a unit), got {value!r}")
        number, given = float(match.group(1)), match.group(2).lower()
    if math.isnan(number):
        raise ConfigError(f"{what} must be a number in {unit}, got NaN")
    factors = _UNITS[unit]
    if given and given not in factors:
        raise ConfigError(f"{what}={value!r}: {given!r} is not a unit of {unit}; use one of {', '.join(factors)}")
    return number * factors.get(given, 1.0)


def normalise(params: Any, field: str, unit: str, prefix: str) -> float:
    """Convert ``params.field`` in place (on a frozen dataclass) to a float in ``unit``, and return it."""
    value = to_unit(getattr(params, field), unit, f"{prefix}: {field}")
    object.__setattr__(params, field, value)
    return value
