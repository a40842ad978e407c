"""One exception root: the CLI turns every :class:`RegbenchError` into a one-line message and exit code 2."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class RegbenchError(Exception):
    """A user-facing error: bad input, a missing folder, an unknown name. Never a bug."""


class DataError(RegbenchError):
    """A dataset folder or file is missing, corrupt or inconsistent."""


class ConfigError(RegbenchError):
    """A configuration value, override or split file is invalid."""


class DataWarning(UserWarning):
    """Something in the data is incomplete but usable (e.g. frames without a scan are skipped)."""


class UnknownNameError(RegbenchError):
    """A name (method, split, perturbation, option) is not known; the message suggests the close ones."""

    def __init__(self, kind: str, name: str, known: Iterable[str]):
        known = sorted(known)
        close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
        hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        if not known:
            listing = " There are none."
        else:
            listing = f" Known: {', '.join(known)}." if len(known) <= 30 else ""
        super().__init__(f"unknown {kind} {name!r}.{hint}{listing}")
        self.kind, self.name, self.close = kind, name, close
