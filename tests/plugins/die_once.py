"""A method whose worker process dies (SIGKILL, as the OOM killer would) the first time it meets one pair; every
later attempt succeeds. The marker file says that it died, and where."""

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regbench.core import Estimate
from regbench.methods import Method


@dataclass(frozen=True)
class DieOnceConfig:
    marker: str = ""  # a file that does not exist yet
    on_points: int = 3997  # the pair whose source has this many points (tests' frame k has 4000 - k)


class DieOnce(Method):
    name = "test-die-once"
    description = "kills its own process on one pair, once"
    Config = DieOnceConfig

    def register(self, source, target):
        marker = Path(self.config.marker)
        if len(source) == self.config.on_points and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return Estimate(np.eye(4), {})
