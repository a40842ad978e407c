"""Boreas in the pyboreas layout.

    ROOT/boreas-YYYY-MM-DD-HH-MM/lidar/<GPSTime>.bin             float32 N x 6 (x, y, z, intensity, laser_id, t)
    ROOT/boreas-YYYY-MM-DD-HH-MM/applanix/lidar_poses.csv        one row per LiDAR scan, named by its GPSTime
    ROOT/boreas-YYYY-MM-DD-HH-MM/calib/T_applanix_lidar.txt      4x4 text matrices (and T_camera_lidar.txt, ...)

The pose of a row is the devkit's ``get_transform``: ``T_enu_lidar = [C, r; 0, 1]`` with r = (easting, northing,
altitude) and ``C = roll(r) @ pitch(p) @ yaw(h)``, where pyboreas' ``roll``, ``pitch`` and ``yaw`` are the
*frame* rotations Rx(r)^T, Ry(p)^T and Rz(h)^T; so ``C = (Rz(h) Ry(p) Rx(r))^T``. The rows are LiDAR poses
already, so no calibration enters the ground truth. World = ENU shifted to the sequence's first position.
Scans are used as recorded (not motion-compensated; the ``time`` attribute is kept for methods that deskew).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import se3
from ..core import Cloud
from ..errors import DataError
from .kitti import read_bin
from .roots import CheckReport
from .sequence import Sequence, SequenceDataset
from .textfile import read_lines

HEADER = "GPSTime,easting,northing,altitude,vel_east,vel_north,vel_up,roll,pitch,heading,angvel_z,angvel_y,angvel_x"
FIELDS = 6
CALIB_FILES = ("T_applanix_lidar.txt",)
LAYOUT = f"""expected Boreas (pyboreas) layout:
  ROOT/boreas-YYYY-MM-DD-HH-MM/lidar/<GPSTime>.bin           (float32 x, y, z, intensity, laser_id, t)
  ROOT/boreas-YYYY-MM-DD-HH-MM/applanix/lidar_poses.csv      (header {HEADER})
  ROOT/boreas-YYYY-MM-DD-HH-MM/calib/T_applanix_lidar.txt    (4x4 matrix, and the other calib files)"""


def rotation_from_rph(roll: float, pitch: float, heading: float) -> np.ndarray:
    """C_enu_lidar from the CSV's roll, pitch, heading (radians), as pyboreas' ``yawPitchRollToRot``."""
    return (se3.rot_z(heading) @ se3.rot_y(pitch) @ se3.rot_x(roll)).T


def rph_from_rotation(C: np.ndarray) -> tuple[float, float, float]:
    """The inverse of :func:`rotation_from_rph`: (roll, pitch, heading) in radians."""
    from scipy.spatial.transform import Rotation

    heading, pitch, roll = Rotation.from_matrix(np.asarray(C).T).as_euler("ZYX")
    return float(roll), float(pitch), float(heading)


def pose_from_row(values) -> np.ndarray:
    """T_enu_lidar of one parsed CSV row (13 numbers in HEADER order)."""
    return se3.make_T(rotation_from_rph(values[7], values[8], values[9]), values[1:4])


def read_lidar_poses(path: Path) -> tuple[list[str], np.ndarray]:
    """(GPSTime strings, (F, 4, 4) T_enu_lidar) from ``applanix/lidar_poses.csv``."""
    lines = read_lines(path, "pose", LAYOUT)
    if not lines or lines[0].strip().replace(" ", "") != HEADER:
        raise DataError(f"{path}: unexpected header {lines[0][:120] if lines else '(empty file)'!r}, "
                        f"expected {HEADER!r}")
    stamps, poses = [], []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split(",")
        try:
            values = [float(v) for v in parts]
            if len(values) != 13 or not np.all(np.isfinite(values)):
                raise ValueError(f"{len(values)} finite numbers, expected 13")
        except ValueError as exc:
            raise DataError(f"corrupt pose file {path}:{number}: {exc}") from None
        stamps.append(parts[0].strip())
        poses.append(pose_from_row(values))
    if not poses:
        raise DataError(f"pose file {path} has no rows")
    return stamps, np.stack(poses)


def write_lidar_poses(path: Path, stamps: list[str], poses: np.ndarray) -> None:
    """Write ``lidar_poses.csv`` for T_enu_lidar poses (velocities written as zeros)."""
    rows = [HEADER]
    for stamp, T in zip(stamps, poses):
        roll, pitch, heading = rph_from_rotation(T[:3, :3])
        e, n, a = T[:3, 3]
        rows.append(",".join([stamp] + [repr(float(v)) for v in (e, n, a, 0, 0, 0, roll, pitch, heading, 0, 0, 0)]))
    Path(path).write_text("\n".join(rows) + "\n")


def read_matrix(path: Path) -> np.ndarray:
    """A 4x4 calibration matrix from a text file."""
    try:
        T = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except FileNotFoundError:
        raise DataError(f"calibration file not found: {path}\n{LAYOUT}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"corrupt calibration file {path}: {exc}") from None
    if T.shape != (4, 4) or se3.rigidity_error(T) > 1e-3:
        raise DataError(f"corrupt calibration file {path}: expected a rigid 4x4 matrix, got shape {T.shape}")
    return T


class BoreasSequence(Sequence):
    """One recorded drive: one frame per row of ``lidar_poses.csv`` (frame k = row k), scans by GPSTime."""

    def __init__(self, root: Path, seq: str):
        self.seq = seq
        self.dir = Path(root) / seq
        if not self.dir.is_dir():
            raise DataError(f"missing folder {self.dir}\n{LAYOUT}")
        self.stamps, enu = read_lidar_poses(self.dir / "applanix" / "lidar_poses.csv")
        self.lidar_poses = enu.copy()
        self.lidar_poses[:, :3, 3] -= enu[0, :3, 3]  # exact in float64; keeps the numbers readable
        lidar = self.dir / "lidar"
        present = {p.stem for p in lidar.glob("*.bin")} if lidar.is_dir() else set()
        self.has_scan = np.array([s in present for s in self.stamps], dtype=bool)
        self.frames = [int(k) for k in np.flatnonzero(self.has_scan)]

    def _check_scans(self) -> None:
        if not self.frames:
            raise DataError(f"no LiDAR scans with a pose row in {self.dir / 'lidar'}\n{LAYOUT}")

    def scan_path(self, frame: int) -> Path:
        if not 0 <= frame < len(self.stamps):
            raise DataError(f"sequence {self.seq} has no frame {frame} ({len(self.stamps)} pose rows)")
        return self.dir / "lidar" / f"{self.stamps[frame]}.bin"

    def load(self, frame: int) -> Cloud:
        data = read_bin(self.scan_path(frame), fields=FIELDS)
        return Cloud(data[:, :3], {"intensity": data[:, 3].copy(), "ring": data[:, 4].copy(),
                                   "time": data[:, 5].copy()})


@dataclass(frozen=True)
class BoreasParams:
    """sequences: Boreas sequence folder names (the PosDiffNet test sequences are in the boreas-* splits)."""

    sequences: tuple[str, ...] = ("boreas-2021-06-17-17-52",)


class BoreasDataset(SequenceDataset[BoreasSequence]):
    """Boreas (Velodyne Alpha-Prime, 128 beams, 10 Hz) with Applanix post-processed LiDAR poses."""

    name = "boreas"
    description = "Boreas in the pyboreas layout (lidar/*.bin, applanix/lidar_poses.csv, calib/)"
    Config = BoreasParams
    gt_provenance = "official"
    scan_reader = "boreas-bin6"
    layout = LAYOUT
    label = "Boreas"

    def open_sequence(self, seq: str) -> BoreasSequence:
        return BoreasSequence(self.root, seq)

    @classmethod
    def check_folder(cls, report: CheckReport) -> None:
        """Counts scans and pose rows per drive; reports unmatched scans, calibration files and truncated scans."""
        root = report.root
        seqs = sorted(p.name for p in root.iterdir()
                      if p.is_dir() and ((p / "applanix").is_dir() or (p / "lidar").is_dir()))
        if not seqs:
            report.problems.append(f"no sequence folders (with applanix/ or lidar/) under {root}")
        for seq in seqs:
            d = root / seq
            scans = sorted((d / "lidar").glob("*.bin")) if (d / "lidar").is_dir() else []
            row = {"sequence": seq, "scans": len(scans), "poses": 0, "paired": 0, "notes": []}
            report.rows.append(row)
            try:
                stamps, _ = read_lidar_poses(d / "applanix" / "lidar_poses.csv")
                row["poses"] = len(stamps)
                names = {p.stem for p in scans}
                row["paired"] = len(names & set(stamps))
                if len(names - set(stamps)):
                    report.problems.append(f"{seq}: {len(names - set(stamps))} scan(s) without a pose row")
                if row["paired"] < len(stamps):
                    row["notes"].append(f"{len(stamps) - row['paired']} posed frames without a scan (skipped)")
            except DataError as exc:
                report.problems.append(f"{seq}: {str(exc).splitlines()[0]}")
            for name in CALIB_FILES:
                try:
                    read_matrix(d / "calib" / name)
                except DataError as exc:
                    report.problems.append(f"{seq}: {str(exc).splitlines()[0]}")
            bad = [p.name for p in scans if p.stat().st_size % (4 * FIELDS) or p.stat().st_size == 0]
            if bad:
                report.problems.append(f"{seq}: {len(bad)} corrupt scan(s) (size not a multiple of {4 * FIELDS} "
                                       f"bytes, or empty): {', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''}")

