"""A consecutive-pair run as trajectories: each sequence's estimates chained into poses, beside its ground truth,
written in the KITTI or TUM format that ``evo_ape`` / ``evo_rpe`` and the KITTI devkit read.

A pair ``SEQ/TTTTTT-SSSSSS`` holds T mapping the source frame S into the target frame T, so with the first
target's pose the identity, ``pose[S] = pose[T] @ T_est`` (and the same with ``T_gt``). The pairs of a sequence
must form a chain: each pair's target is the previous pair's source (consecutive pairs, any stride). A failed
pair keeps its stored transform (the initial guess), so the chain goes on and the failure is counted.
TUM timestamps are the frame numbers (seconds): the run stores no clock, and evo associates the two files by them.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import RegbenchError
from .store import matrices, read_run

_PAIR_ID = re.compile(r"^(?P<seq>.*)/(?P<target>\d+)-(?P<source>\d+)$")
FORMATS = ("kitti", "tum")


@dataclass
class Trajectory:
    """One sequence: frame numbers (F,), estimated and ground-truth LiDAR poses (F, 4, 4), failed pairs."""

    seq: str
    frames: np.ndarray
    est: np.ndarray
    gt: np.ndarray
    failed: int

    @property
    def file_stem(self) -> str:
        """The sequence as a file name ('.' of a generic folder's root is 'root'; '/' becomes '_')."""
        return "root" if self.seq in (".", "") else re.sub(r"[^\w.-]", "_", self.seq)


def parse_pair_id(pair_id: str) -> tuple[str, int, int]:
    """(sequence, target frame, source frame) of a stored pair id."""
    match = _PAIR_ID.match(pair_id)
    if match is None:
        raise RegbenchError(f"pair {pair_id!r} is not named SEQ/TARGET-SOURCE: it comes from no sequence of frames, "
                            f"so it chains into no trajectory")
    return match["seq"], int(match["target"]), int(match["source"])


def chain(T: np.ndarray) -> np.ndarray:
    """(N + 1, 4, 4) poses from N relative transforms (each mapping frame k + 1 into frame k), starting at I."""
    poses = np.empty((len(T) + 1, 4, 4))
    poses[0] = np.eye(4)
    for k, step in enumerate(T):
        poses[k + 1] = poses[k] @ step
    return poses


def trajectories(df) -> list[Trajectory]:
    """The run's pairs (a pairs DataFrame) chained per sequence, in the order the sequences first appear."""
    if not len(df):
        raise RegbenchError("the run holds no pairs: there is no trajectory to export")
    parsed = [parse_pair_id(str(p)) for p in df["pair_id"]]
    est, gt = matrices(df, "est"), matrices(df, "gt")
    failed = (df["status"] != "ok").to_numpy()
    out = []
    for seq in dict.fromkeys(p[0] for p in parsed):
        rows = sorted((k for k, p in enumerate(parsed) if p[0] == seq), key=lambda k: parsed[k][1])
        for a, b in zip(rows, rows[1:]):
            if parsed[b][1] != parsed[a][2]:
                raise RegbenchError(
                    f"the pairs of sequence {seq!r} do not form a chain: pair {parsed[b][1]}-{parsed[b][2]} follows "
                    f"{parsed[a][1]}-{parsed[a][2]}; a trajectory needs a consecutive-pair run with no pair missing "
                    f"(protocol consecutive, one contiguous range of frames)")
        frames = np.array([parsed[rows[0]][1]] + [parsed[k][2] for k in rows])
        bad = ~np.isfinite(est[rows]).all(axis=(1, 2))
        if bad.any():
            raise RegbenchError(f"sequence {seq!r}: {int(bad.sum())} pairs have no stored estimate")
        out.append(Trajectory(seq, frames, chain(est[rows]), chain(gt[rows]), int(failed[rows].sum())))
    return out


def write_kitti(path: Path, poses: np.ndarray) -> None:
    """KITTI odometry format: the 3x4 row-major pose, 12 numbers per line."""
    np.savetxt(path, poses[:, :3, :4].reshape(len(poses), 12), fmt="%.9e")


def write_tum(path: Path, stamps: np.ndarray, poses: np.ndarray) -> None:
    """TUM format: ``timestamp tx ty tz qx qy qz qw`` per line (scipy's quaternion order is TUM's)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
    np.savetxt(path, np.column_stack([stamps, poses[:, :3, 3], q]), fmt="%.9f")


def export_run(run_dir: Path | str, out: Path | str, fmt: Literal["kitti", "tum"]) -> list[dict[str, Any]]:
    """Write ``SEQ_est.*`` and ``SEQ_gt.*`` per sequence (``.txt`` KITTI, ``.tum`` TUM) and ``export.json`` into
    ``out``; returns what was written per sequence."""
    if fmt not in FORMATS:
        raise RegbenchError(f"unknown trajectory format {fmt!r}; choose one of {', '.join(FORMATS)}")
    meta, df = read_run(run_dir)
    trajs = trajectories(df)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for traj in trajs:
            files = {}
            for kind, poses in (("est", traj.est), ("gt", traj.gt)):
                path = out / f"{traj.file_stem}_{kind}.{'txt' if fmt == 'kitti' else 'tum'}"
                if fmt == "kitti":
                    write_kitti(path, poses)
                else:
                    write_tum(path, traj.frames.astype(np.float64), poses)
                files[kind] = path.name
            written.append({"sequence": traj.seq, "frames": [int(traj.frames[0]), int(traj.frames[-1])],
                            "poses": len(traj.frames), "failed_pairs": traj.failed, **files})
        about = {"run_id": meta["run_id"], "method": meta["method"], "split": meta["split"], "format": fmt,
                 "frame": "LiDAR; each sequence starts at the identity at its first frame",
                 "timestamps": "frame numbers (TUM only)", "sequences": written}
        (out / "export.json").write_text(json.dumps(about, indent=2))
    except OSError as exc:
        raise RegbenchError(f"cannot write into {out}: {exc.strerror or exc}") from None
    return written
