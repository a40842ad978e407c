"""The dataset contract: sequences of frames (a cloud and a LiDAR pose each)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..core import Cloud


@dataclass(frozen=True)
class NoParams:
    pass


class Dataset:
    """Frames grouped in sequences, each with a LiDAR pose in a common world frame.

    ``poses(seq)`` returns an (F, 4, 4) float64 array of world <- LiDAR transforms for ``frame_ids(seq)``;
    the relative ground truth of a pair (i, j) is ``inv(W_i) @ W_j`` (maps scan j into scan i).
    ``gt_provenance`` names where those poses come from. ``Params`` is a dataclass of the dataset's split
    parameters (overridable with ``-s key=value``).
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    gt_provenance: ClassVar[str] = "official"

    def __init__(self, params=None, data_root: Path | None = None):
        self.params = params if params is not None else self.Params()
        self.data_root = data_root

    def prepare(self, progress=None) -> None:
        """Make the data available (the simulator generates and caches here); a no-op for datasets on disk."""

    def sequences(self) -> list[str]:
        raise NotImplementedError

    def frame_ids(self, seq: str) -> list[int]:
        raise NotImplementedError

    def poses(self, seq: str) -> np.ndarray:
        raise NotImplementedError

    def load(self, seq: str, frame: int) -> Cloud:
        raise NotImplementedError
