"""Datasets on disk read one sequence at a time: the per-sequence reader contract and the dataset that caches them.

A format module writes a :class:`Sequence` subclass (how one sequence's poses and scans lie on disk) and a
:class:`SequenceDataset` subclass that says how to open one (``open_sequence``); the dataset API (``frame_ids``,
``poses``, ``track``, ``scan_path``, ``load``) is the same delegation for every such format, so it lives here.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from ..core import Cloud
from ..errors import DataWarning
from .base import DiskDataset
from .protocols import Track


class Sequence:
    """One sequence of a dataset on disk: its posed frames and which of them have a scan.

    Subclasses fill, in ``__init__``: ``seq`` (the name), ``lidar_poses`` ((F, 4, 4) world <- LiDAR poses of
    every posed frame; None for a format that allows a sequence without poses), ``has_scan`` ((F,) bool) and
    ``frames`` (the posed frames with a scan, ascending); they implement :meth:`scan_path`, :meth:`load` and
    :meth:`_check_scans`.
    """

    seq: str
    lidar_poses: np.ndarray
    has_scan: np.ndarray
    frames: list[int]
    _checked: bool = False

    def require_scans(self) -> None:
        """Raise when the sequence has no usable scan; warn once about the frames that are skipped."""
        if self._checked:
            return
        self._check_scans()
        self._checked = True
        skipped = self._skipped()
        if skipped:
            # stacklevel 3 skips this method and the dataset's _seq: the warning names the accessor called
            warnings.warn(f"sequence {self.seq}: {skipped}; they are skipped", DataWarning, stacklevel=3)

    def _check_scans(self) -> None:
        """Raise a DataError (with the format's LAYOUT) when the sequence cannot give a single scan."""
        raise NotImplementedError

    def _skipped(self) -> str:
        """What :meth:`require_scans` warns about ("" for nothing): by default the posed frames without a scan."""
        missing = len(self.lidar_poses) - len(self.frames)
        return f"{missing} of {len(self.lidar_poses)} posed frames have no scan" if missing else ""

    def positions(self) -> np.ndarray:
        """(F, 3) the positions the distance walk measures: the LiDAR's, unless the format's reference differs."""
        return self.lidar_poses[:, :3, 3]

    def poses(self) -> np.ndarray:
        """(len(frames), 4, 4) world <- LiDAR poses of the frames with a scan."""
        return self.lidar_poses[self.frames]

    def track(self) -> Track:
        """Every posed frame, for the pose-based protocols (see :class:`.protocols.Track`)."""
        return Track(list(range(len(self.lidar_poses))), self.lidar_poses, self.positions(), self.has_scan.copy())

    def scan_path(self, frame: int) -> Path:
        raise NotImplementedError

    def load(self, frame: int) -> Cloud:
        raise NotImplementedError


SequenceT = TypeVar("SequenceT", bound=Sequence)


class SequenceDataset(DiskDataset, Generic[SequenceT]):
    """A dataset on disk whose sequences are read by :class:`Sequence` objects, each opened once and cached.

    Subclasses implement :meth:`open_sequence`; ``sequences()`` lists ``params.sequences`` unless overridden.
    Accessors that need scans (``frame_ids``, ``poses``, ``track`` by default) check for them once per sequence;
    ``scan_path`` and ``load`` do not, so a single frame can be read from a sequence with gaps.
    """

    def __init__(self, params: Any = None, data_root: Path | None = None):
        super().__init__(params, data_root)
        self._seqs: dict[str, SequenceT] = {}

    def open_sequence(self, seq: str) -> SequenceT:
        """Read sequence ``seq`` (its poses and the list of its scans) without requiring scans."""
        raise NotImplementedError

    def _seq(self, seq: str, require_scans: bool = True) -> SequenceT:
        if seq not in self._seqs:
            self._seqs[seq] = self.open_sequence(seq)
        if require_scans:
            self._seqs[seq].require_scans()
        return self._seqs[seq]

    def sequences(self) -> list[str]:
        return list(self.params.sequences)

    def frame_ids(self, seq: str) -> list[int]:
        return self._seq(seq).frames

    def poses(self, seq: str) -> np.ndarray:
        return self._seq(seq).poses()

    def track(self, seq: str, require_scans: bool = True) -> Track:
        """Every posed frame of ``seq``; with ``require_scans=False`` a sequence without scans is fine."""
        return self._seq(seq, require_scans).track()

    def scan_path(self, seq: str, frame: int) -> Path:
        return self._seq(seq, require_scans=False).scan_path(frame)

    def load(self, seq: str, frame: int) -> Cloud:
        return self._seq(seq, require_scans=False).load(frame)
