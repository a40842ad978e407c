"""The two sides of the realism battery, read from datasets: a split's dataset (the simulator, or any other) and
a folder of real scans in KITTI layout.

Both sides are read the same way: ``scans`` evenly spaced frames of one sequence (raw scans, no voxel grid),
near pairs (frames 2-4 m apart) and consecutive pairs, evenly spaced over the sequence's candidates, and the
poses of every sequence for the drive statistics. A pair's ground truth is the dataset's relative pose; a real
dataset's (official) poses are refined by regbench's ICP recipe (``gt.refine = "icp"``, cached), because the
official KITTI poses are off by decimetres on some frames, more than the ICP bias being measured.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..datasets.pairlist import PairEntry
from ..errors import DataError
from .realism import Pair, Side

NEAR_M = (2.0, 4.0)


def _spaced(items: list, k: int) -> list:
    if len(items) <= k:
        return list(items)
    return [items[int(i)] for i in np.linspace(0, len(items) - 1, k).round()]


def side_of(dataset, name: str, seq: str | None, scans: int, pairs: int, refine: bool,
            drive_poses: list[np.ndarray] | None = None, icp_pairs: int | None = None) -> Side:
    """Read one side from ``dataset`` (sequence ``seq``, default its first): ``pairs`` near pairs and
    ``icp_pairs`` (default ``pairs``) consecutive ones."""
    from ..datasets.refine import GtParams, refine_entries

    dataset.prepare()
    seqs = dataset.sequences()
    seq = seq or seqs[0]
    if seq not in seqs:
        raise DataError(f"{name} has sequences {', '.join(seqs)}; there is no sequence {seq!r}")
    frames = list(dataset.frame_ids(seq))
    poses = np.asarray(dataset.poses(seq), dtype=np.float64)
    if len(frames) < 2:
        raise DataError(f"{name} sequence {seq} has {len(frames)} scan(s); the battery needs at least 2")
    position = poses[:, :3, 3]

    def entry(i: int, j: int) -> PairEntry:  # target i, source j: T maps scan j into scan i
        return PairEntry(seq, frames[i], frames[j], np.linalg.inv(poses[i]) @ poses[j], dataset.gt_provenance)

    near = [(i, j) for i in range(len(frames)) for j in range(i + 1, len(frames))
            if NEAR_M[0] <= np.linalg.norm(position[j] - position[i]) <= NEAR_M[1]]
    near = [entry(i, j) for i, j in _spaced(near, pairs)]
    consecutive = [entry(i, i + 1) for i in _spaced(list(range(len(frames) - 1)), icp_pairs or pairs)]
    if refine:
        near, consecutive = (refine_entries(dataset, e, GtParams(refine="icp")) for e in (near, consecutive))

    def load(frame: int) -> np.ndarray:
        return np.asarray(dataset.load(seq, frame).validate(f"scan {seq}/{frame:06d}").points, dtype=np.float64)

    cache: dict[int, np.ndarray] = {}

    def scan(frame: int) -> np.ndarray:
        if frame not in cache:
            cache[frame] = load(frame)
        return cache[frame]

    def pair(e: PairEntry) -> Pair:
        return Pair(f"{seq}/{e.source}->{e.target}", scan(e.source), scan(e.target), np.asarray(e.T))

    drives = drive_poses if drive_poses is not None else [np.asarray(dataset.poses(s)) for s in seqs]
    return Side(name, [scan(f) for f in _spaced(frames, scans)], [pair(e) for e in near],
                [pair(e) for e in consecutive], drives)


def kitti_drives(root: Path, Tr: np.ndarray) -> list[np.ndarray]:
    """The poses of every ``poses/XX.txt`` under a KITTI root as LiDAR poses, ``inv(Tr) P Tr`` with one sequence's
    calibration ``Tr`` (the drive statistics need no scans, and other sequences may lack their calib.txt; KITTI's
    calibrations differ by millimetres between recording days)."""
    from ..datasets.kitti import read_poses

    return [np.linalg.inv(Tr)[None] @ read_poses(p) @ Tr[None] for p in sorted((Path(root) / "poses").glob("*.txt"))]


def real_side(root: Path, seq: str | None, scans: int, pairs: int, icp_pairs: int | None = None) -> Side:
    """Real scans in KITTI layout at ``root``: sequence ``seq`` (default the first with scans)."""
    from ..datasets.kitti import KittiDataset, KittiParams

    root = Path(root)
    if not (root / "sequences").is_dir():
        raise DataError(f"--against {root}: not a KITTI-layout root (no 'sequences' folder)")
    if seq is None:
        with_scans = sorted(p.parent.parent.name for p in (root / "sequences").glob("*/velodyne/*.bin"))
        if not with_scans:
            raise DataError(f"--against {root}: no sequence with scans under sequences/*/velodyne")
        seq = with_scans[0]
    dataset = KittiDataset(KittiParams(sequences=(seq,)), data_root=root)
    return side_of(dataset, f"real ({root.name} {seq})", seq, scans, pairs, refine=True,
                   drive_poses=kitti_drives(root, dataset.velo_to_cam(seq)), icp_pairs=icp_pairs)
