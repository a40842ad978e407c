"""Registration methods. Each module imports its heavy library inside the method, never at import time."""

from .base import Method, NoConfig

__all__ = ["Method", "NoConfig"]
