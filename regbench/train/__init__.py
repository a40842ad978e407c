"""Training learned methods: ``regbench train`` (see docs/training.md).

- :mod:`.protocol`: what a method class implements to be trainable, and the check for it.
- :mod:`.data`: the training / validation pairs of a split, their seeded random streams, augmentation.
- :mod:`.trainer`: the loop (Adam + StepLR of the paper by default), checkpoints every epoch, resume, best.pt.
- :mod:`.report`: loss curves (PNG), per-epoch metrics (CSV / JSON), the run's facts (command, wall time, machine).
"""

from .protocol import TRAINING_PROTOCOL, require_trainable
from .trainer import TrainOptions, TrainResult, train

__all__ = ["TRAINING_PROTOCOL", "TrainOptions", "TrainResult", "require_trainable", "train"]
