"""KITTI odometry layout: reading and writing.

    ROOT/sequences/XX/velodyne/NNNNNN.bin   float32 N x 4 (x, y, z, reflectance)
    ROOT/sequences/XX/calib.txt             a `Tr:` line (velodyne -> cam0, 3x4 row-major)
    ROOT/poses/XX.txt                       one 3x4 row-major cam0 pose per line

The simulator writes its sequences in this same layout, so one reader serves real and simulated data.
LiDAR poses are ``W_k = inv(Tr) @ P_k @ Tr`` (world <- velodyne, world = cam0 frame of frame 0 moved into the
velodyne convention), so that ``inv(W_i) @ W_j = inv(Tr) inv(P_i) P_j Tr`` as in PROTOCOLS.md.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import Cloud
from ..errors import DataError, DataWarning
from .. import se3
from .base import Dataset

LAYOUT = """expected KITTI odometry layout:
  ROOT/sequences/XX/velodyne/NNNNNN.bin  (float32 x, y, z, reflectance)
  ROOT/sequences/XX/calib.txt            (with a 'Tr:' line)
  ROOT/poses/XX.txt                      (3x4 row-major poses, one line per frame)"""


def read_bin(path: Path, fields: int = 4) -> np.ndarray:
    """Read a float32 scan of ``fields`` values per point; a truncated or corrupt file is a DataError."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError(f"scan file not found: {path}") from None
    if size % (4 * fields):
        raise DataError(
            f"corrupt scan {path}: {size} bytes is not a multiple of {4 * fields} "
            f"({fields} float32 values per point); the file is truncated or not a KITTI .bin"
        )
    return np.fromfile(path, dtype=np.float32).reshape(-1, fields)


def write_bin(path: Path, points: np.ndarray, intensity: np.ndarray) -> None:
    """Write an N x 4 float32 scan atomically (a reader never sees half a file)."""
    data = np.concatenate([points.astype(np.float32), intensity.astype(np.float32).reshape(-1, 1)], axis=1)
    tmp = Path(f"{path}.tmp{os.getpid()}")
    data.tofile(tmp)
    os.replace(tmp, path)


def read_poses(path: Path) -> np.ndarray:
    """(F, 4, 4) poses from a KITTI pose file."""
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except FileNotFoundError:
        raise DataError(f"pose file not found: {path}\n{LAYOUT}") from None
    except ValueError as exc:
        raise DataError(f"corrupt pose file {path}: {exc}") from None
    if values.shape[1] != 12:
        raise DataError(f"corrupt pose file {path}: {values.shape[1]} numbers per line, expected 12")
    poses = np.tile(np.eye(4), (len(values), 1, 1))
    poses[:, :3, :4] = values.reshape(-1, 3, 4)
    return poses


def write_poses(path: Path, poses: np.ndarray) -> None:
    np.savetxt(path, np.asarray(poses)[:, :3, :4].reshape(len(poses), 12), fmt="%.9e")


def read_calib_tr(path: Path) -> np.ndarray:
    """The velodyne -> cam0 transform from a calib.txt ``Tr:`` line."""
    try:
        lines = Path(path).read_text().splitlines()
    except FileNotFoundError:
        raise DataError(f"calibration file not found: {path}\n{LAYOUT}") from None
    for line in lines:
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            try:
                return se3.from_3x4_row([float(v) for v in rest.split()])
            except ValueError:
                break
    raise DataError(f"{path} has no valid 'Tr:' line (12 numbers)")


def write_calib_tr(path: Path, Tr: np.ndarray) -> None:
    Path(path).write_text("Tr: " + " ".join(f"{v:.12e}" for v in se3.to_3x4_row(Tr)) + "\n")


class KittiSequence:
    """One sequence of a KITTI-layout root: its scans, calibration and LiDAR poses."""

    def __init__(self, root: Path, seq: str):
        self.root, self.seq = Path(root), seq
        self.scan_dir = self.root / "sequences" / seq / "velodyne"
        if not self.scan_dir.is_dir():
            raise DataError(f"missing folder {self.scan_dir}\n{LAYOUT}")
        Tr = read_calib_tr(self.root / "sequences" / seq / "calib.txt")
        cam_poses = read_poses(self.root / "poses" / f"{seq}.txt")
        self.lidar_poses = se3.inv(Tr)[None] @ cam_poses @ Tr[None]
        present = sorted(int(p.stem) for p in self.scan_dir.glob("*.bin") if p.stem.isdigit())
        self.frames = [f for f in present if f < len(cam_poses)]
        if not self.frames:
            raise DataError(f"no scans with poses in {self.scan_dir}\n{LAYOUT}")
        missing = len(cam_poses) - len(self.frames)
        if missing:
            warnings.warn(f"sequence {seq}: {missing} of {len(cam_poses)} posed frames have no scan; they are skipped",
                          DataWarning, stacklevel=2)

    def poses(self) -> np.ndarray:
        return self.lidar_poses[self.frames]

    def load(self, frame: int) -> Cloud:
        data = read_bin(self.scan_dir / f"{frame:06d}.bin")
        return Cloud(data[:, :3], {"intensity": data[:, 3].copy()})


@dataclass(frozen=True)
class KittiParams:
    sequences: tuple[str, ...] = ("10",)


class KittiDataset(Dataset):
    """KITTI odometry (velodyne scans, official poses) from ``--data-root`` or ``$REGBENCH_KITTI_ROOT``."""

    name = "kitti"
    description = "KITTI odometry in its own layout (sequences/XX/velodyne, calib.txt, poses/XX.txt)"
    Params = KittiParams
    gt_provenance = "official"

    def __init__(self, params=None, data_root: Path | None = None):
        super().__init__(params, data_root)
        root = data_root or os.environ.get("REGBENCH_KITTI_ROOT")
        if not root:
            raise DataError(f"no KITTI data root: pass --data-root DIR or set REGBENCH_KITTI_ROOT\n{LAYOUT}")
        self.root = Path(root).expanduser()
        if not (self.root / "sequences").is_dir():
            raise DataError(f"KITTI data root {self.root} has no 'sequences' folder\n{LAYOUT}")
        self._seqs: dict[str, KittiSequence] = {}

    def _seq(self, seq: str) -> KittiSequence:
        if seq not in self._seqs:
            self._seqs[seq] = KittiSequence(self.root, seq)
        return self._seqs[seq]

    def sequences(self) -> list[str]:
        return list(self.params.sequences)

    def frame_ids(self, seq: str) -> list[int]:
        return self._seq(seq).frames

    def poses(self, seq: str) -> np.ndarray:
        return self._seq(seq).poses()

    def load(self, seq: str, frame: int) -> Cloud:
        return self._seq(seq).load(frame)
