"""The dataset contract: sequences of frames (a cloud and a LiDAR pose each).

Everything a dataset can tell the harness is declared on :class:`Dataset` with a default, so that a new
dataset's author sees the whole contract here: four required methods (``sequences``, ``frame_ids``, ``poses``,
``load``) and five optional capabilities (``track``, ``listed_pairs``, ``covariance``, ``scan_path`` /
``scan_reader``, ``check``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..config import ConfiguredPlugin, NoOptions
from ..core import Cloud
from ..errors import ConfigError, DataError
from .roots import CheckReport, resolve_root

if TYPE_CHECKING:
    from .pairlist import PairEntry
    from .protocols import Track


NoParams = NoOptions  # the name a dataset's plugin knows it by


class Dataset(ConfiguredPlugin):
    """Frames grouped in sequences, each with a LiDAR pose in a common world frame.

    ``poses(seq)`` returns an (F, 4, 4) float64 array of world <- LiDAR transforms for ``frame_ids(seq)``;
    the relative ground truth of a pair (i, j) is ``inv(W_i) @ W_j`` (maps scan j into scan i).
    ``gt_provenance`` names where those poses come from. ``Config`` is a dataclass of the dataset's split
    parameters (overridable with ``-s key=value``).
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    Config: ClassVar[type] = NoParams
    gt_provenance: ClassVar[str] = "official"
    data_version: ClassVar[int | None] = None  # a generated dataset's version, part of every split's identity

    def __init__(self, params=None, data_root: Path | None = None):
        self.params = params if params is not None else self.Config()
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

    # -- optional capabilities: the defaults say "not provided" -------------------------------------------------

    def track(self, seq: str, require_scans: bool = True) -> Track:
        """The frames of ``seq`` with poses, LiDAR positions and which have a scan, for pose-based protocols. By
        default every frame of :meth:`frame_ids` has a scan and its position is its pose's translation."""
        from .protocols import Track

        frames = list(self.frame_ids(seq))
        poses = np.asarray(self.poses(seq), dtype=np.float64)
        return Track(frames, poses, poses[:, :3, 3], np.ones(len(frames), dtype=bool))

    def listed_pairs(self, seq: str) -> list[PairEntry]:
        """The pairs the dataset itself lists for ``seq`` (protocol ``listed``, e.g. 3DMatch's gt.log)."""
        raise ConfigError(f"dataset {self.name!r} lists no pairs of its own; use protocol consecutive or distance")

    def covariance(self, seq: str, target: int, source: int) -> np.ndarray | None:
        """The 6x6 gt.info covariance of pair (target, source), for the 3DMatch recall; None: not provided."""
        return None

    def scan_path(self, seq: str, frame: int) -> Path | None:
        """The file a scan is read from, keying the scan and ground-truth caches; None: not cacheable."""
        return None

    @property
    def scan_reader(self) -> str:
        """Names how :meth:`load` turns a scan file into points (part of the cache keys)."""
        return type(self).name

    @classmethod
    def check(cls, root: Path, root_source: str = "") -> CheckReport | None:
        """``regbench data check``'s report on a root folder; None for a dataset not read from a folder."""
        return None


class DiskDataset(Dataset):
    """A dataset read from a root folder on disk, found by :func:`.roots.resolve_root` and checked on creation.

    Subclasses set ``layout`` (the module's LAYOUT text, shown with every error about the folder) and ``label``
    (how messages name the dataset, e.g. "KITTI"); a format that needs more than an existing folder overrides
    :meth:`check_root`. ``root_source`` says where the root came from (``--data-root``, a variable, the config).
    ``check`` (``regbench data check``) reports on a root without opening it as a dataset: subclasses fill the
    report in :meth:`check_folder`.
    """

    layout: ClassVar[str] = ""
    label: ClassVar[str] = ""

    def __init__(self, params: Any = None, data_root: Path | None = None):
        super().__init__(params, data_root)
        self.root, self.root_source = resolve_root(self.name, data_root, self.layout)
        self.check_root()

    def check_root(self) -> None:
        """Raise a DataError when ``self.root`` cannot hold this dataset; by default it only has to exist."""
        if not self.root.is_dir():
            raise DataError(f"{self.label} data root {self.root} does not exist\n{self.layout}")

    @classmethod
    def check(cls, root: Path, root_source: str = "") -> CheckReport:
        """Per-sequence counts of what is at ``root`` and the problems found there, for ``regbench data check``."""
        report = CheckReport(cls.name, Path(root), root_source, cls.layout)
        if not report.root.is_dir():
            report.problems.append(f"data root {report.root} does not exist")  # nothing below it to count
            return report
        cls.check_folder(report)
        return report

    @classmethod
    def check_folder(cls, report: CheckReport) -> None:
        """Add the rows and problems of the folder ``report.root`` (which exists) to ``report``."""
        raise NotImplementedError
