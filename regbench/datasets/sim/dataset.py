"""``sim``: the built-in LiDAR simulator as a dataset, generated on first use and cached in KITTI layout."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ...core import Cloud
from ...errors import ConfigError, DataError
from ..base import Dataset
from ..kitti import KittiSequence
from .generate import SIM_VERSION, params_root, prepare_sequences, sequence_name
from .params import SimParams


class SimDataset(Dataset):
    """Simulated urban drives seen by a KITTI-like 64-beam LiDAR, with exact ground-truth poses.

    The sequences are simulated on first use (``prepare``, or lazily by any accessor) into
    ``<cache>/sim/v<version>-<params hash>/`` and then read back with the KITTI reader, so they behave
    exactly like KITTI odometry sequences. ``data_root`` overrides the cache root (``$REGBENCH_CACHE``,
    else ``~/.cache/regbench``).
    """

    name = "sim"
    description = "Built-in LiDAR simulator: seeded urban drives, 64-beam HDL-64E-like scans, exact poses"
    Config = SimParams
    gt_provenance = "simulator"
    data_version = SIM_VERSION  # in the split's identity: a new world is a new split

    def __init__(self, params: SimParams | None = None, data_root: Path | None = None):
        super().__init__(params, data_root)
        if not isinstance(self.params, SimParams):
            raise ConfigError(f"sim expects SimParams, got {type(self.params).__name__}")
        self.root = params_root(self.params, data_root)
        self._seqs: dict[str, KittiSequence] | None = None

    def prepare(self, progress: Callable[[int, int], None] | None = None) -> None:
        """Simulate the sequences missing from the cache; ``progress(done_frames, total_frames)``."""
        prepare_sequences(self.params, self.root, progress)
        self._seqs = {}

    def _seq(self, seq: str) -> KittiSequence:
        if self._seqs is None:
            self.prepare()
        if seq not in self.sequences():
            raise DataError(f"sim has sequences {', '.join(self.sequences())}; there is no sequence {seq!r}")
        if seq not in self._seqs:
            self._seqs[seq] = KittiSequence(self.root, seq)
        return self._seqs[seq]

    def sequences(self) -> list[str]:
        if self._seqs is None:
            self.prepare()
        return [sequence_name(k) for k in range(self.params.sequences)]

    def frame_ids(self, seq: str) -> list[int]:
        return self._seq(seq).frames

    def poses(self, seq: str) -> np.ndarray:
        return self._seq(seq).poses()

    def scan_path(self, seq: str, frame: int) -> Path:
        return self._seq(seq).scan_path(frame)

    def load(self, seq: str, frame: int) -> Cloud:
        return self._seq(seq).load(frame)
