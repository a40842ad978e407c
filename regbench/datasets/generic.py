"""A generic folder of scans with poses (KITTI or TUM format) or a pair list.

    ROOT/[SEQ/]scans/<frame>.bin|.ply|.pcd    .bin: float32 N x bin_fields (x, y, z[, intensity, ...]);
                                              .ply / .pcd: read by Open3D (an 'intensity' attribute is kept)
    ROOT/[SEQ/]poses.txt                      KITTI format: one 3x4 row-major world <- sensor pose per line
    ROOT/[SEQ/]poses_tum.txt                  TUM format: 'timestamp tx ty tz qx qy qz qw' per line
    ROOT/[SEQ/]pairs.txt                      a regbench pair list (protocol "listed"), instead of or beside poses;
                                              its frame numbers are this folder's, its sequence column is ignored

Sequences are the sub-folders that hold a ``scans/`` folder, or ROOT itself (sequence ".") when it holds one.
Frame numbers: without poses or with KITTI poses (line k is frame k), a scan named by an integer below one million
is that frame (``000012.ply`` is frame 12), so a pairs.txt names the same scans with or without poses.txt; with
any other names (timestamps such as ``251370668.pcd`` or nanoseconds, as recorders write them; words) the frames
are the files present, in numeric (else text) order: the k-th scan is frame k. With TUM poses, row k is frame k and a scan belongs to it when its
name, read as seconds, is within ``tum_max_dt_s`` of the row's timestamp. The poses are sensor poses: no
calibration is applied.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from ..core import Cloud
from ..errors import ConfigError, DataError
from . import pairlist
from .kitti import read_bin, read_poses
from .pairlist import PairEntry
from .protocols import Track
from .roots import CheckReport
from .sequence import Sequence, SequenceDataset
from .validate import check_ply

SCAN_SUFFIXES = (".bin", ".ply", ".pcd")
LAYOUT = """expected generic layout (one sequence per sub-folder, or ROOT itself as sequence '.'):
  ROOT/[SEQ/]scans/<frame>.bin|.ply|.pcd   (.bin: float32 x, y, z[, intensity])
  ROOT/[SEQ/]poses.txt                     (KITTI format: 12 numbers per line)  or
  ROOT/[SEQ/]poses_tum.txt                 (TUM format: timestamp tx ty tz qx qy qz qw)  and/or
  ROOT/[SEQ/]pairs.txt                     (a regbench pair list, for protocol 'listed')"""


def read_point_file(path: Path, bin_fields: int = 4) -> Cloud:
    """A cloud from .bin (float32, ``bin_fields`` per point) or .ply / .pcd (Open3D); corrupt files are DataErrors."""
    path = Path(path)
    if path.suffix == ".bin":
        data = read_bin(path, fields=bin_fields)
        return Cloud(data[:, :3], {"intensity": data[:, 3].copy()} if bin_fields >= 4 else {})
    if not path.is_file():
        raise DataError(f"scan file not found: {path}")
    import open3d as o3d

    # Open3D reads a truncated PLY without an error (the missing points are garbage): its header is checked first
    declared = check_ply(path) if path.suffix.lower() == ".ply" else None
    pcd = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in pcd.point or pcd.is_empty():
        if path.stat().st_size > 0 and not _empty_header(path):
            raise DataError(f"corrupt point cloud {path}: Open3D could not read it")
        return Cloud(np.zeros((0, 3), dtype=np.float32))
    points = pcd.point.positions.numpy()
    if declared is not None and len(points) != declared:
        raise DataError(f"corrupt point cloud {path}: {len(points)} points read, its header declares {declared}")
    attrs = {"intensity": pcd.point.intensity.numpy().reshape(-1).astype(np.float32)} \
        if "intensity" in pcd.point else {}
    return Cloud(points, attrs)


def _empty_header(path: Path) -> bool:
    """Whether a .ply / .pcd declares zero points (a valid empty cloud rather than a corrupt file)."""
    head = path.read_bytes()[:4096].decode("ascii", "replace")
    return bool(re.search(r"^element vertex 0\s*$|^POINTS 0\s*$", head, re.M))


def read_tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (F,), poses (F, 4, 4)) from a TUM trajectory; '#' lines are comments."""
    from scipy.spatial.transform import Rotation

    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2, comments="#")
    except FileNotFoundError:
        raise DataError(f"pose file not found: {path}\n{LAYOUT}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"corrupt TUM pose file {path}: {exc}") from None
    if values.size == 0 or values.shape[1] != 8 or not np.isfinite(values).all():
        raise DataError(f"corrupt TUM pose file {path}: expected 8 finite numbers per line "
                        f"(timestamp tx ty tz qx qy qz qw)")
    quats = values[:, 4:8]
    norms = np.linalg.norm(quats, axis=1)
    if np.any(np.abs(norms - 1) > 1e-3):
        raise DataError(f"corrupt TUM pose file {path}: quaternion of line {int(np.argmax(np.abs(norms - 1))) + 1} "
                        f"is not unit length")
    poses = np.tile(np.eye(4), (len(values), 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(quats / norms[:, None]).as_matrix()  # scipy order: x, y, z, w
    poses[:, :3, 3] = values[:, 1:4]
    return values[:, 0], poses


def write_tum(path: Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(poses)[:, :3, :3]).as_quat()
    rows = np.column_stack([stamps, np.asarray(poses)[:, :3, 3], q])
    np.savetxt(path, rows, fmt="%.9f")


@dataclass(frozen=True)
class GenericParams:
    """sequences: sub-folder names ("." = ROOT itself; empty = every folder with a scans/ folder);
    pose_format: "auto" picks poses.txt or poses_tum.txt, whichever exists; bin_fields: float32 values per point
    in .bin scans; tum_max_dt_s: how far a scan's name (seconds) may be from its TUM timestamp."""

    sequences: tuple[str, ...] = ()
    pose_format: Literal["auto", "kitti", "tum"] = "auto"
    bin_fields: int = 4
    tum_max_dt_s: float = 0.005

    def __post_init__(self) -> None:
        if self.bin_fields < 3:
            raise ConfigError(f"generic: bin_fields must be >= 3 (x, y, z), got {self.bin_fields}")


class GenericSequence(Sequence):
    """One folder of scans: ``frame_file`` maps a frame to its scan; ``lidar_poses`` is None without a pose file
    (such a sequence can only give the pairs of its pairs.txt)."""

    lidar_poses: np.ndarray | None

    def __init__(self, root: Path, seq: str, p: GenericParams):
        self.seq, self.dir, self.p = seq, (root if seq == "." else root / seq), p
        scan_dir = self.dir / "scans"
        if not scan_dir.is_dir():
            raise DataError(f"missing folder {scan_dir}\n{LAYOUT}")
        files = sorted(f for f in scan_dir.iterdir() if f.suffix in SCAN_SUFFIXES)
        stems = [f.stem for f in files]
        if len(set(stems)) != len(stems):
            raise DataError(f"{scan_dir}: two scans share a name with different extensions")
        self.files = dict(zip(stems, files))
        self.pose_file = self._pose_file()
        self.frame_file: dict[int, Path] = {}
        if self.pose_file is None or self.pose_file.name == "poses.txt":
            # the same numbering with or without poses.txt, so a pairs.txt means the same scans either way
            # a user's pose file may print rotations with 6 decimals (errors up to ~3e-6): 1e-5, not KITTI's 1e-6
            self.lidar_poses = read_poses(self.pose_file, tol=1e-5) if self.pose_file is not None else None
            if _frame_numbers(stems):
                self.frame_file = {int(s): f for s, f in self.files.items()}
            else:
                self.frame_file = dict(enumerate(self.files[s] for s in _natural(stems)))
        else:
            stamps, self.lidar_poses = read_tum(self.pose_file)
            self.frame_file = self._match_tum(stamps)
        n = len(self.lidar_poses) if self.lidar_poses is not None else max(self.frame_file, default=-1) + 1
        self.has_scan = np.zeros(n, dtype=bool)
        self.has_scan[[k for k in self.frame_file if k < n]] = True
        self.frames = [int(k) for k in np.flatnonzero(self.has_scan)]

    def _pose_file(self) -> Path | None:
        kitti, tum = self.dir / "poses.txt", self.dir / "poses_tum.txt"
        fmt = self.p.pose_format
        if fmt == "auto":
            if kitti.is_file() and tum.is_file():
                raise DataError(f"{self.dir} has both poses.txt and poses_tum.txt: choose with -s pose_format=kitti|tum")
            return kitti if kitti.is_file() else tum if tum.is_file() else None
        path = kitti if fmt == "kitti" else tum
        if not path.is_file():
            raise DataError(f"pose file not found: {path}\n{LAYOUT}")
        return path

    def _match_tum(self, stamps: np.ndarray) -> dict[int, Path]:
        out = {}
        order = np.argsort(stamps)
        for stem, path in self.files.items():
            try:
                t = float(stem)
            except ValueError:
                raise DataError(f"{path}: with TUM poses a scan must be named by its timestamp in seconds") from None
            k = int(np.searchsorted(stamps[order], t))
            near = [order[c] for c in (k - 1, k) if 0 <= c < len(stamps)]
            best = min(near, key=lambda c: abs(stamps[c] - t))
            if abs(stamps[best] - t) <= self.p.tum_max_dt_s:
                out[int(best)] = path
        return out

    def _check_scans(self) -> None:
        if self.lidar_poses is None:
            raise DataError(f"sequence {self.seq} has no poses.txt or poses_tum.txt: its pairs can only come from "
                            f"pairs.txt (protocol 'listed')\n{LAYOUT}")
        if not self.frames:
            raise DataError(f"no scans with poses in {self.dir / 'scans'}\n{LAYOUT}")

    def _skipped(self) -> str:
        # scans without a pose are skipped here too (TUM stamps that match no scan, extra numbered files)
        missing = len(self.lidar_poses) - len(self.frames)
        unposed = len(self.files) - len(self.frames)
        return (f"{missing} of {len(self.lidar_poses)} posed frames have no scan and {unposed} scans have no pose"
                if missing or unposed else "")

    def track(self) -> Track:
        if self.lidar_poses is None:
            self.require_scans()  # raises: a sequence without poses has no track, even poses-only
        return super().track()

    def scan_path(self, frame: int) -> Path:
        if frame not in self.frame_file:
            raise DataError(f"sequence {self.seq} has no scan for frame {frame}")
        return self.frame_file[frame]

    def load(self, frame: int) -> Cloud:
        return read_point_file(self.scan_path(frame), self.p.bin_fields)


class GenericDataset(SequenceDataset[GenericSequence]):
    """Any folder of scans (.bin / .ply / .pcd) with KITTI or TUM poses, or with a pair list."""

    name = "generic"
    description = "A folder of .bin / .ply / .pcd scans with KITTI or TUM poses, or a pair list (pairs.txt)"
    Config = GenericParams
    gt_provenance = "official"
    layout = LAYOUT
    label = "generic"

    @property
    def scan_reader(self) -> str:
        return f"generic-bin{self.params.bin_fields}-open3d"

    def open_sequence(self, seq: str) -> GenericSequence:
        return GenericSequence(self.root, seq, self.params)

    def sequences(self) -> list[str]:
        if self.params.sequences:
            return list(self.params.sequences)
        found = [p.name for p in sorted(self.root.iterdir()) if (p / "scans").is_dir()]
        found = (["."] if (self.root / "scans").is_dir() else []) + found
        if not found:
            raise DataError(f"no scans/ folder in {self.root} or its sub-folders\n{LAYOUT}")
        return found

    def listed_pairs(self, seq: str) -> list[PairEntry]:
        s = self._seq(seq, require_scans=False)
        path = s.dir / "pairs.txt"
        if not path.is_file():
            raise DataError(f"protocol 'listed' needs {path}\n{LAYOUT}")
        entries = pairlist.read(path)
        for e in entries:
            for frame in (e.target, e.source):
                if frame not in s.frame_file:
                    raise DataError(f"{path}: pair {e.target}-{e.source} names frame {frame}, which has no scan")
        return [PairEntry(seq, e.target, e.source, e.T, e.provenance) for e in entries]

    @classmethod
    def check_folder(cls, report: CheckReport) -> None:
        """Counts scans and poses per sequence folder; reports pose files, pair lists, unposed and corrupt scans."""
        root = report.root
        try:
            seqs = cls(GenericParams(), data_root=root).sequences()
        except DataError as exc:
            report.problems.append(str(exc).splitlines()[0])
            return
        for seq in seqs:
            row = {"sequence": seq, "scans": 0, "poses": 0, "paired": 0, "notes": []}
            report.rows.append(row)
            try:
                s = GenericSequence(Path(root), seq, GenericParams())
            except DataError as exc:
                report.problems.append(f"{seq}: {str(exc).splitlines()[0]}")
                continue
            n_poses = 0 if s.lidar_poses is None else len(s.lidar_poses)
            row.update(scans=len(s.files), poses=n_poses, paired=len(s.frames))
            row["notes"].append(s.pose_file.name if s.pose_file else "no poses")
            if (s.dir / "pairs.txt").is_file():
                try:
                    row["notes"].append(f"pairs.txt: {len(pairlist.read(s.dir / 'pairs.txt'))} pairs")
                except DataError as exc:
                    report.problems.append(f"{seq}: {exc}")
            if s.lidar_poses is not None and len(s.files) > len(s.frames):
                report.problems.append(f"{seq}: {len(s.files) - len(s.frames)} scan(s) without a pose")
            bad = [f.name for f in s.files.values() if f.suffix == ".bin" and (f.stat().st_size % 16 or not f.stat().st_size)]
            if bad:
                report.problems.append(f"{seq}: {len(bad)} corrupt .bin scan(s) (size not a multiple of 16 bytes, "
                                       f"or empty): {', '.join(bad[:5])}")


#: Integer names below this are frame numbers (KITTI's six digits, ``000012.ply``); larger ones are timestamps.
MAX_FRAME_NUMBER = 10**6


def _frame_numbers(stems: list[str]) -> bool:
    """Whether scan names are frame numbers (``000012``) rather than timestamps (``251370668``,
    ``1616323565123456789``): a recorder's timestamps number the scans, they are not frame indices, and
    treating them as such would make a frame table as long as the largest timestamp."""
    return bool(stems) and all(s.isdigit() and int(s) < MAX_FRAME_NUMBER for s in stems)


def _natural(stems: list[str]) -> list[str]:
    """Names in numeric order when they are all numbers, else in text order."""
    try:
        return sorted(stems, key=float)
    except ValueError:
        return sorted(stems)


__all__ = ["GenericDataset", "GenericParams", "read_point_file", "read_tum", "write_tum"]
