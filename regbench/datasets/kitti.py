"""KITTI odometry layout: reading and writing.

    ROOT/sequences/XX/velodyne/NNNNNN.bin   float32 N x 4 (x, y, z, reflectance)
    ROOT/sequences/XX/calib.txt             a `Tr:` line (velodyne -> cam0, 3x4 row-major)
    ROOT/poses/XX.txt                       one 3x4 row-major cam0 pose per line

The simulator writes its sequences in this same layout, so one reader serves real and simulated data.
The root comes from ``--data-root``, ``$REGBENCH_KITTI_ROOT`` or the user config (see roots.py).
LiDAR poses are ``W_k = inv(Tr) @ P_k @ Tr`` (world <- velodyne, world = cam0 frame of frame 0 moved into the
velodyne convention), so that ``inv(W_i) @ W_j = inv(Tr) inv(P_i) P_j Tr`` as in PROTOCOLS.md.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import se3
from ..core import Cloud
from ..errors import DataError
from ..files import atomic_write
from .roots import CheckReport
from .sequence import Sequence, SequenceDataset
from .textfile import read_lines
from .validate import RIGID_TOL, check_pose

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
            f"({fields} float32 values per point); the file is truncated or not such a scan"
        )
    return np.fromfile(path, dtype=np.float32).reshape(-1, fields)


def write_bin(path: Path, points: np.ndarray, intensity: np.ndarray) -> None:
    """Write an N x 4 float32 scan atomically (a reader never sees half a file)."""
    data = np.concatenate([points.astype(np.float32), intensity.astype(np.float32).reshape(-1, 1)], axis=1)
    atomic_write(path, data.tofile)


def read_poses(path: Path, tol: float = RIGID_TOL) -> np.ndarray:
    """(F, 4, 4) poses from a KITTI pose file, each rigid to ``tol`` (a line that is not is a DataError)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # an empty file is reported below, as a DataError
            values = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except FileNotFoundError:
        raise DataError(f"pose file not found: {path}\n{LAYOUT}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise DataError(f"corrupt pose file {path}: {exc}") from None
    if values.size == 0:
        raise DataError(f"pose file {path} is empty")
    if not np.isfinite(values).all():
        raise DataError(f"corrupt pose file {path}: NaN or infinite values")
    if values.shape[1] != 12:
        raise DataError(f"corrupt pose file {path}: {values.shape[1]} numbers per line, expected 12")
    poses = np.tile(np.eye(4), (len(values), 1, 1))
    poses[:, :3, :4] = values.reshape(-1, 3, 4)
    R = poses[:, :3, :3]
    errors = np.maximum(np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2)), np.abs(np.linalg.det(R) - 1))
    if (errors > tol).any():
        line = int(np.argmax(errors > tol))
        check_pose(poses[line], f"{path}:{line + 1}", tol=tol)
    return poses


def write_poses(path: Path, poses: np.ndarray) -> None:
    np.savetxt(path, np.asarray(poses)[:, :3, :4].reshape(len(poses), 12), fmt="%.9e")


def read_calib_tr(path: Path) -> np.ndarray:
    """The velodyne -> cam0 transform from a calib.txt ``Tr:`` line."""
    for number, line in enumerate(read_lines(path, "calibration", LAYOUT), 1):
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            try:
                Tr = se3.from_3x4_row([float(v) for v in rest.split()])
            except ValueError:
                break
            return check_pose(Tr, f"{path}:{number}", "velodyne-to-camera calibration Tr")
    raise DataError(f"{path} has no valid 'Tr:' line (12 numbers)")


def write_calib_tr(path: Path, Tr: np.ndarray) -> None:
    Path(path).write_text("Tr: " + " ".join(f"{v:.12e}" for v in se3.to_3x4_row(Tr)) + "\n")


class KittiSequence(Sequence):
    """One sequence of a KITTI-layout root: its scans, calibration and poses.

    ``frames`` are the frames with both a pose and a scan (a frame without a scan is skipped, with one warning);
    ``cam_poses`` / ``lidar_poses`` cover every posed frame. With ``require_scans=False`` a sequence without a
    velodyne folder is accepted (pairs from poses alone, ``regbench data pairs --poses-only``).
    """

    def __init__(self, root: Path, seq: str, require_scans: bool = True):
        self.root, self.seq = Path(root), seq
        self.scan_dir = self.root / "sequences" / seq / "velodyne"
        if require_scans and not self.scan_dir.is_dir():
            raise DataError(f"missing folder {self.scan_dir}\n{LAYOUT}")
        self.Tr = read_calib_tr(self.root / "sequences" / seq / "calib.txt")
        self.cam_poses = read_poses(self.root / "poses" / f"{seq}.txt")
        self.lidar_poses = se3.inv(self.Tr)[None] @ self.cam_poses @ self.Tr[None]
        self.has_scan = np.zeros(len(self.cam_poses), dtype=bool)
        numbers = self._scan_numbers()
        beyond = [f for f in numbers if f >= len(self.cam_poses)]
        if beyond:  # a short poses file: those scans would be dropped without a word
            raise DataError(f"{self.root / 'poses' / f'{seq}.txt'} has {len(self.cam_poses)} poses, but "
                            f"{self.scan_dir} has {len(beyond)} scan(s) beyond them (frame {beyond[0]} and on): "
                            f"the pose file is truncated, or belongs to another sequence")
        self.has_scan[numbers] = True
        self.frames = [int(f) for f in np.flatnonzero(self.has_scan)]
        if require_scans:
            self.require_scans()

    def _check_scans(self) -> None:
        if not self.scan_dir.is_dir():
            raise DataError(f"missing folder {self.scan_dir}\n{LAYOUT}")
        if not self.frames:
            raise DataError(f"no scans with poses in {self.scan_dir}\n{LAYOUT}")

    def _scan_numbers(self) -> list[int]:
        if not self.scan_dir.is_dir():
            return []
        return sorted(int(p.stem) for p in self.scan_dir.glob("*.bin") if p.stem.isdigit())

    def positions(self) -> np.ndarray:
        """cam0 positions: what the reference 10 m walk measures (see :class:`.protocols.Track`)."""
        return self.cam_poses[:, :3, 3]

    def scan_path(self, frame: int) -> Path:
        return self.scan_dir / f"{frame:06d}.bin"

    def load(self, frame: int) -> Cloud:
        data = read_bin(self.scan_path(frame))
        return Cloud(data[:, :3], {"intensity": data[:, 3].copy()})


@dataclass(frozen=True)
class KittiParams:
    """sequences: the two-digit sequence names to use (PosDiffNet tests on 10; the 10 m protocol on 08-10)."""

    sequences: tuple[str, ...] = ("10",)


class KittiDataset(SequenceDataset[KittiSequence]):
    """KITTI odometry (velodyne scans, official poses); root from ``--data-root``, ``$REGBENCH_KITTI_ROOT`` or
    ``[data_roots] kitti`` in the user config."""

    name = "kitti"
    description = "KITTI odometry in its own layout (sequences/XX/velodyne, calib.txt, poses/XX.txt)"
    Config = KittiParams
    gt_provenance = "official"
    scan_reader = "kitti-bin4"
    layout = LAYOUT
    label = "KITTI"

    def check_root(self) -> None:
        # the sequences/ folder, not just the root: a wrong --data-root (one level too high) is the usual mistake
        if not (self.root / "sequences").is_dir():
            raise DataError(f"{self.label} data root {self.root} has no 'sequences' folder\n{LAYOUT}")

    def velo_to_cam(self, seq: str) -> np.ndarray:
        """The sequence's velodyne -> cam0 calibration (its ``Tr``), e.g. for FCGF's ground-truth recipe."""
        return self._seq(seq, require_scans=False).Tr

    def open_sequence(self, seq: str) -> KittiSequence:
        # scans are checked by the accessors that need them, so a poses-only sequence still gives a track
        return KittiSequence(self.root, seq, require_scans=False)

    def _seq(self, seq: str, require_scans: bool = True) -> KittiSequence:
        try:
            return super()._seq(seq, require_scans)
        except DataError as exc:
            present = complete_sequences(self.root)
            if seq in present:  # the sequence is there and broken: its own error says how
                raise
            raise DataError(partial_download(self.label, self.sequences(), present, str(exc).splitlines()[0])
                            + f"\n{LAYOUT}") from None

    @classmethod
    def check_folder(cls, report: CheckReport) -> None:
        """Counts scans and poses per sequence; reports calibration, mismatches and truncated scans (by size)."""
        root = report.root
        for sub in ("sequences", "poses"):
            if not (root / sub).is_dir():
                report.problems.append(f"missing folder {root / sub}")
        names = {p.name for p in (root / "sequences").glob("*") if p.is_dir()} | \
            {p.stem for p in (root / "poses").glob("*.txt")}
        if not names and not report.problems:
            report.problems.append(f"no sequences under {root / 'sequences'} and no pose files under "
                                   f"{root / 'poses'}")
        for seq in sorted(names):
            report.rows.append(_check_sequence(root, seq, report.problems))



def complete_sequences(root: Path) -> dict[str, int]:
    """The sequences at ``root`` with scans, a calibration and poses: name -> number of scans."""
    out = {}
    for seq_dir in sorted(p for p in (Path(root) / "sequences").glob("*") if p.is_dir()):
        scans = sum(1 for _ in (seq_dir / "velodyne").glob("*.bin")) if (seq_dir / "velodyne").is_dir() else 0
        if scans and (seq_dir / "calib.txt").is_file() and (Path(root) / "poses" / f"{seq_dir.name}.txt").is_file():
            out[seq_dir.name] = scans
    return out


def partial_download(label: str, wanted: list[str], present: dict[str, int], why: str) -> str:
    """The error of a split whose sequences are not all downloaded: which it needs, which are here, and the
    ``-s sequences=`` that runs what is."""
    missing = [s for s in wanted if s not in present]
    text = (f"the split needs {label} sequence{'s' if len(wanted) > 1 else ''} {', '.join(wanted)}; "
            f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not here with scans, calibration and "
            f"poses ({why})")
    if not present:
        return text + "; no sequence here has them (a poses-only download?)"
    found = ", ".join(f"{s} ({n} scans)" for s, n in present.items())
    return text + f". Found complete: {found}. Run what is there with -s sequences={','.join(present)}"


def _check_sequence(root: Path, seq: str, problems: list[str]) -> dict:
    scan_dir = root / "sequences" / seq / "velodyne"
    scans = sorted(scan_dir.glob("*.bin")) if scan_dir.is_dir() else []
    row = {"sequence": seq, "scans": len(scans), "poses": 0, "paired": 0, "notes": []}
    if not (root / "sequences" / seq).is_dir():  # nothing but poses/XX.txt: normal for a partial download
        try:
            row["poses"] = len(read_poses(root / "poses" / f"{seq}.txt"))
            row["notes"].append("only poses (normal for a partial download)")
        except DataError as exc:
            problems.append(f"{seq}: {str(exc).splitlines()[0]}")
        return row
    try:
        n_poses = len(read_poses(root / "poses" / f"{seq}.txt"))
        row["poses"] = n_poses
    except DataError as exc:
        n_poses = None
        problems.append(f"{seq}: {str(exc).splitlines()[0]}")
    try:
        read_calib_tr(root / "sequences" / seq / "calib.txt")
    except DataError as exc:
        problems.append(f"{seq}: {str(exc).splitlines()[0]}")
    if not scan_dir.is_dir():
        row["notes"].append("no velodyne folder (poses only)")
    bad = [p.name for p in scans
           if not p.stem.isdigit() or not p.is_file() or p.stat().st_size % 16 or p.stat().st_size == 0]
    if bad:
        problems.append(f"{seq}: {len(bad)} corrupt or misnamed scan(s) (size not a multiple of 16 bytes, empty, "
                        f"not a file, or not NNNNNN.bin): {', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''}")
    numbers = {int(p.stem) for p in scans if p.stem.isdigit()}
    if n_poses is not None:
        row["paired"] = sum(1 for f in numbers if f < n_poses)
        extra = sorted(f for f in numbers if f >= n_poses)
        if extra:
            problems.append(f"{seq}: {len(extra)} scan(s) beyond the last pose (frame {extra[0]} and on)")
        if scan_dir.is_dir() and row["paired"] < n_poses:
            row["notes"].append(f"{n_poses - row['paired']} posed frames without a scan (skipped)")
    return row
