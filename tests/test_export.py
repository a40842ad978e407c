"""Trajectory export: a consecutive-pair run chained into KITTI / TUM files that evo reads; the KITTI odometry
metrics checked against the devkit's definition worked out by hand on made-up trajectories."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from regbench import se3
from regbench.cli import main
from regbench.errors import RegbenchError
from regbench.metrics.odometry import SEGMENT_LENGTHS_M, segment_errors
from regbench.runs.store import PairResult, read_run
from regbench.runs.trajectory import trajectories

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _line(steps: list[np.ndarray]) -> np.ndarray:
    poses = [np.eye(4)]
    for step in steps:
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def _segments(frames: int) -> list[tuple[int, float]]:
    """(first, L) of the devkit's segments on a straight 1 m-per-frame path: every 10th frame, ending at the first
    frame more than L metres on, i.e. frame first + L + 1, when the sequence reaches it."""
    return [(first, length) for first in range(0, frames, 10) for length in SEGMENT_LENGTHS_M
            if first + int(length) + 1 <= frames - 1]


def test_kitti_odometry_errors_follow_the_devkit_definition():
    frames = 905
    gt = _line([se3.make_T(None, [1.0, 0, 0])] * (frames - 1))
    segments = _segments(frames)
    assert len(segments) > 100
    # 1 % too long steps: every segment's translation error is 1 % of its L + 1 metres, no rotation error
    scaled = segment_errors(gt, _line([se3.make_T(None, [1.01, 0, 0])] * (frames - 1)))
    assert len(scaled) == len(segments)
    expected = np.mean([0.01 * (length + 1) / length for _, length in segments]) * 100
    assert scaled.trans_pct == pytest.approx(expected, rel=1e-9)
    assert scaled.rot_deg_per_100m == pytest.approx(0.0, abs=1e-5)
    # a yaw drift of delta per frame: a segment's rotation error is delta (L + 1)
    delta = np.radians(0.002)
    drift = segment_errors(gt, _line([se3.make_T(se3.rot_z(delta), [1.0, 0, 0])] * (frames - 1)))
    expected = np.degrees(np.mean([delta * (length + 1) / length for _, length in segments])) * 100
    assert drift.rot_deg_per_100m == pytest.approx(expected, rel=1e-6)
    assert drift.trans_pct > 0
    # a path shorter than 100 m has no segment
    assert len(segment_errors(gt[:90], gt[:90])) == 0


def _export(run_dir: Path, fmt: str, out: Path) -> str:
    result = CliRunner().invoke(main, ["export", str(run_dir), "--format", fmt, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return result.output


def test_export_is_read_by_evo_as_the_chained_estimates_and_ground_truth(tiny_kitti, tmp_path):
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    root, split, lidar_poses = tiny_kitti
    run_dir = tmp_path / "run"
    result = CliRunner().invoke(main, ["run", "--plugin", EXAMPLE, "-m", "centroid", "--split", str(split),
                                       "--data-root", str(root), "--out", str(run_dir)])
    assert result.exit_code == 0, result.output
    _, df = read_run(run_dir)
    T_est = [PairResult.from_values(row).T_est for row in df.to_dict("records")]
    gt_expected = np.stack([se3.inv(lidar_poses[0]) @ P for P in lidar_poses])  # from the fixture's own poses

    text = _export(run_dir, "kitti", tmp_path / "kitti")
    assert "evo_ape kitti" in text and "KITTI odometry errors" in text
    gt = file_interface.read_kitti_poses_file(str(tmp_path / "kitti" / "00_gt.txt"))
    est = file_interface.read_kitti_poses_file(str(tmp_path / "kitti" / "00_est.txt"))
    np.testing.assert_allclose(np.stack(gt.poses_se3), gt_expected, atol=1e-6)
    est_poses = np.stack(est.poses_se3)
    assert len(est_poses) == len(lidar_poses)
    for k, T in enumerate(T_est):  # each relative pose of the file is the pair's stored estimate
        np.testing.assert_allclose(se3.inv(est_poses[k]) @ est_poses[k + 1], T, atol=1e-6)

    _export(run_dir, "tum", tmp_path / "tum")
    gt_tum = file_interface.read_tum_trajectory_file(str(tmp_path / "tum" / "00_gt.tum"))
    est_tum = file_interface.read_tum_trajectory_file(str(tmp_path / "tum" / "00_est.tum"))
    np.testing.assert_array_equal(gt_tum.timestamps, np.arange(len(lidar_poses)))
    gt_tum, est_tum = sync.associate_trajectories(gt_tum, est_tum)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((gt_tum, est_tum))
    ours = np.linalg.norm(est_poses[:, :3, 3] - gt_expected[:, :3, 3], axis=1)
    assert ape.get_statistic(metrics.StatisticsType.max) == pytest.approx(ours.max(), abs=1e-6)
    assert ours.max() > 1e-3  # the centroid baseline is not exact: the comparison could fail
    about = json.loads((tmp_path / "tum" / "export.json").read_text())
    assert about["sequences"][0]["poses"] == len(lidar_poses) and about["format"] == "tum"


def _frame(pair_ids: list[str]) -> pd.DataFrame:
    T = se3.make_T(None, [1.0, 0, 0])
    rows = [PairResult(p, k, T, np.eye(4), T).values() for k, p in enumerate(pair_ids)]
    return pd.DataFrame(rows)


def test_pairs_that_are_not_a_chain_are_refused_in_one_line():
    assert [t.frames.tolist() for t in trajectories(_frame(["a/000002-000004", "a/000000-000002"]))] == [[0, 2, 4]]
    with pytest.raises(RegbenchError, match="do not form a chain: pair 2-3 follows 0-1"):
        trajectories(_frame(["a/000000-000001", "a/000002-000003"]))
    with pytest.raises(RegbenchError, match="not named SEQ/TARGET-SOURCE"):
        trajectories(_frame(["cloud_bin_0-cloud_bin_1"]))


def test_export_of_a_missing_folder_is_one_line(tmp_path):
    result = CliRunner().invoke(main, ["export", str(tmp_path / "nope")])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_the_report_has_an_odometry_section_for_consecutive_runs(tmp_path):
    from .conftest import write_kitti, write_split

    root = tmp_path / "kitti"
    write_kitti(root, frames=112, step_m=1.0)  # 111 m of path: segments of 100 m from frames 0 and 10
    split = write_split(tmp_path / "long.toml")
    run_dir = tmp_path / "run"
    result = CliRunner().invoke(main, ["run", "-m", "identity", "--split", str(split), "--data-root", str(root),
                                       "--out", str(run_dir)])
    assert result.exit_code == 0, result.output
    [traj] = trajectories(read_run(run_dir)[1])
    errors = segment_errors(traj.gt, traj.est)
    assert len(errors) == 2
    result = CliRunner().invoke(main, ["report", str(run_dir), "--no-plots"])
    assert result.exit_code == 0, result.output
    section = result.output.split("## Odometry (KITTI devkit metrics)")[1]
    line = next(row for row in section.splitlines() if row.startswith("| identity"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[2:] == ["00", "111", "2", f"{errors.trans_pct:.2f}", f"{errors.rot_deg_per_100m:.3f}"]
    # the identity estimate stays at the start: a segment's error is its whole ground-truth motion
    assert errors.trans_pct > 90
