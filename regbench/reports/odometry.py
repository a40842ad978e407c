"""The report's odometry section: for runs of consecutive pairs, the estimates chained into trajectories
(:mod:`regbench.runs.trajectory`) and scored with the KITTI devkit's metrics (:mod:`regbench.metrics.odometry`):
translation error in % and rotation error in deg / 100 m over the 100-800 m segments, per sequence and pooled."""

from __future__ import annotations

from collections.abc import Iterable

from ..errors import RegbenchError
from ..metrics.odometry import SegmentErrors, path_distances, segment_errors
from ..runs.trajectory import trajectories
from .tables import Run

NOTE = ("The estimates of consecutive pairs chained into one trajectory per sequence (LiDAR frame) and scored as the "
        "KITTI odometry devkit does: every 10th frame starts a segment of 100, 200, ..., 800 m of ground-truth path; "
        "errors are the segments' mean translation error (% of the length) and rotation error (deg / 100 m). "
        "Sequences with under 100 m of path have no segment. `regbench export RUN_DIR` writes the trajectories "
        "for evo.")


def is_consecutive(run: Run) -> bool:
    protocol = ((run.meta.get("split_config") or {}).get("protocol") or {}).get("name")
    return protocol == "consecutive"


TITLE = "Odometry (KITTI devkit metrics)"
HEADER = ("Row", "Split", "Sequence", "Path (m)", "Segments", "t_err (%)", "r_err (deg/100 m)")


def odometry_rows(runs: Iterable[Run]) -> tuple[tuple[str, ...], ...]:
    """One line per run and sequence with a segment (and a pooled line for a run of several); none when no run
    of consecutive pairs has 100 m of path."""
    rows = []
    for run in runs:
        if not is_consecutive(run):
            continue
        try:
            trajs = trajectories(run.pairs)
        except RegbenchError:  # pairs missing from the chain (a partial run): no trajectory to score
            continue
        parts = []
        for traj in trajs:
            errors = segment_errors(traj.gt, traj.est)
            if not len(errors):
                continue
            parts.append(errors)
            rows.append(_row(run, traj.seq, float(path_distances(traj.gt)[-1]), errors))
        if len(parts) > 1:
            rows.append(_row(run, "all", float("nan"), SegmentErrors.pooled(parts)))
    return tuple(rows)


def _row(run: Run, seq: str, path_m: float, errors: SegmentErrors) -> tuple[str, ...]:
    return (run.row, run.split_group, seq, "-" if path_m != path_m else f"{path_m:.0f}", str(len(errors)),
            f"{errors.trans_pct:.2f}", f"{errors.rot_deg_per_100m:.3f}")
