"""The KITTI odometry metrics, as the KITTI devkit's ``evaluate_odometry.cpp`` computes them.

For every 10th frame as a start and every segment length L in 100, 200, ..., 800 m (path length along the
ground truth), the segment ends at the first frame whose path distance exceeds the start's by more than L; the
error of the segment is ``inv(inv(E_a) @ E_b) @ (inv(G_a) @ G_b)`` (E estimated, G ground-truth poses). Its
rotation angle divided by L and its translation norm divided by L are the segment's errors; the devkit's figures
are their means over every segment of every sequence: translation error in % (x 100) and rotation error in
deg/m, printed here as deg/100 m (x 100). Sequences shorter than 100 m of path have no segment.

The devkit computes them on camera-frame poses; regbench's trajectories are the LiDAR's (the rotation errors are
the same, the translation errors differ by the lever arm of the calibration, a few cm per segment).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import se3

SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
STEP_FRAMES = 10  # the devkit's step between segment starts


@dataclass(frozen=True)
class SegmentErrors:
    """Per-segment errors of one or more sequences: start frame, length L (m), rotation error / L (rad/m),
    translation error / L (m/m)."""

    first: np.ndarray
    length_m: np.ndarray
    rot_rad_per_m: np.ndarray
    trans_per_m: np.ndarray

    def __len__(self) -> int:
        return len(self.first)

    @property
    def trans_pct(self) -> float:
        """Mean translation error in % (NaN without a segment)."""
        return float(np.mean(self.trans_per_m) * 100) if len(self) else float("nan")

    @property
    def rot_deg_per_100m(self) -> float:
        """Mean rotation error in deg / 100 m (NaN without a segment)."""
        return float(np.degrees(np.mean(self.rot_rad_per_m)) * 100) if len(self) else float("nan")

    @staticmethod
    def pooled(parts: list[SegmentErrors]) -> SegmentErrors:
        """Several sequences' segments together, as the devkit averages them."""
        if not parts:
            return SegmentErrors(*(np.zeros(0) for _ in range(4)))
        return SegmentErrors(*(np.concatenate([getattr(p, f) for p in parts])
                               for f in ("first", "length_m", "rot_rad_per_m", "trans_per_m")))


def path_distances(poses: np.ndarray) -> np.ndarray:
    """(F,) distance travelled along ``poses`` (F, 4, 4) up to each frame (the devkit's trajectoryDistances)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def rotation_angle(T: np.ndarray) -> float:
    """The rotation angle (rad) of T, as the devkit's rotationError (clipped arccos of (trace - 1) / 2)."""
    d = 0.5 * (T[0, 0] + T[1, 1] + T[2, 2] - 1.0)
    return float(np.arccos(max(min(d, 1.0), -1.0)))


def segment_errors(gt: np.ndarray, est: np.ndarray, lengths: tuple[float, ...] = SEGMENT_LENGTHS_M,
                   step: int = STEP_FRAMES) -> SegmentErrors:
    """The devkit's calcSequenceErrors for ground-truth and estimated poses (F, 4, 4) of one sequence."""
    gt, est = np.asarray(gt, dtype=np.float64), np.asarray(est, dtype=np.float64)
    if gt.shape != est.shape or gt.ndim != 3 or gt.shape[1:] != (4, 4):
        raise ValueError(f"segment_errors needs two (F, 4, 4) pose arrays of one length, got {gt.shape}, {est.shape}")
    dist = path_distances(gt)
    rows = []
    for first in range(0, len(gt), step):
        for length in lengths:
            after = np.flatnonzero(dist[first:] > dist[first] + length)
            if not len(after):
                continue
            last = first + int(after[0])
            delta_gt = se3.inv(gt[first]) @ gt[last]
            delta_est = se3.inv(est[first]) @ est[last]
            error = se3.inv(delta_est) @ delta_gt
            rows.append((first, length, rotation_angle(error) / length, np.linalg.norm(error[:3, 3]) / length))
    values = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return SegmentErrors(values[:, 0].astype(int), values[:, 1], values[:, 2], values[:, 3])
