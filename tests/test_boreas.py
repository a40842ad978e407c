"""Boreas in the pyboreas layout: the pose construction checked against the devkit's definition, a round trip
through lidar_poses.csv, scans that line up under the ground truth, and clear errors."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from regbench import se3
from regbench.datasets import boreas
from regbench.datasets.boreas import BoreasDataset, BoreasParams
from regbench.errors import DataError, DataWarning
from regbench.split import Split

from .conftest import structured_scene

SEQ = "boreas-2021-09-14-20-00"


# pyboreas.utils.utils, transcribed: the devkit's definition that the loader must match.
def devkit_roll(r):
    return np.array([[1, 0, 0], [0, np.cos(r), np.sin(r)], [0, -np.sin(r), np.cos(r)]])


def devkit_pitch(p):
    return np.array([[np.cos(p), 0, -np.sin(p)], [0, 1, 0], [np.sin(p), 0, np.cos(p)]])


def devkit_yaw(y):
    return np.array([[np.cos(y), np.sin(y), 0], [-np.sin(y), np.cos(y), 0], [0, 0, 1]])


def devkit_get_transform(gt):
    T = np.identity(4)
    T[0:3, 0:3] = devkit_roll(gt[7]) @ devkit_pitch(gt[8]) @ devkit_yaw(gt[9])  # yawPitchRollToRot(gt[9], gt[8], gt[7])
    T[0:3, 3] = gt[1:4]
    return T


def write_boreas(root: Path, frames: int = 5, seed: int = 0, skip_scan: int | None = None) -> list[np.ndarray]:
    """A pyboreas-layout sequence: CSV rows with chosen angles, scans made with the devkit's poses."""
    rng = np.random.default_rng(seed)
    world = structured_scene(rng, 4000).astype(np.float64) + [628_000.0, 4_850_000.0, 150.0]
    seq = root / SEQ
    for sub in ("lidar", "applanix", "calib"):
        (seq / sub).mkdir(parents=True, exist_ok=True)
    rows, poses = [boreas.HEADER], []
    for k in range(frames):
        stamp = 1631664000_000000 + k * 100_000
        roll, pitch, heading = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.3 + 0.04 * k
        gt = [stamp, 628_010.0 + 1.5 * k, 4_850_005.0 + 0.4 * k, 151.0 + 0.01 * k, 15, 4, 0, roll, pitch, heading,
              0, 0, 0]
        rows.append(",".join(str(v) for v in gt))
        T = devkit_get_transform(gt)
        poses.append(T)
        if k != skip_scan:
            local = se3.apply(se3.inv(T), world[k:])
            n = len(local)
            data = np.column_stack([local, rng.uniform(0, 1, n), rng.integers(0, 128, n), rng.uniform(0, 0.1, n)])
            data.astype(np.float32).tofile(seq / "lidar" / f"{stamp}.bin")
    (seq / "applanix" / "lidar_poses.csv").write_text("\n".join(rows) + "\n")
    np.savetxt(seq / "calib" / "T_applanix_lidar.txt", se3.make_T(se3.rot_z(np.pi / 2), [0, 0.3, 0.5]))
    return poses


def test_pose_construction_matches_the_devkit():
    rng = np.random.default_rng(7)
    for _ in range(20):
        gt = [0, *rng.uniform(-1e3, 1e3, 3), 0, 0, 0, *rng.uniform(-np.pi, np.pi, 3), 0, 0, 0]
        np.testing.assert_allclose(boreas.pose_from_row(gt), devkit_get_transform(gt), atol=1e-12)
        C = boreas.rotation_from_rph(*gt[7:10])
        np.testing.assert_allclose(C.T @ C, np.eye(3), atol=1e-12)
        # the inverse recovers the angles (away from gimbal lock) and the same rotation
        roll, pitch, heading = boreas.rph_from_rotation(C)
        np.testing.assert_allclose(boreas.rotation_from_rph(roll, pitch, heading), C, atol=1e-12)


def test_round_trip_through_lidar_poses_csv(tmp_path):
    poses = write_boreas(tmp_path)
    stamps, read = boreas.read_lidar_poses(tmp_path / SEQ / "applanix" / "lidar_poses.csv")
    np.testing.assert_allclose(read, poses, atol=1e-9)
    out = tmp_path / "again.csv"
    boreas.write_lidar_poses(out, stamps, read)
    stamps2, read2 = boreas.read_lidar_poses(out)
    assert stamps2 == stamps
    np.testing.assert_allclose(read2, read, atol=1e-9)


def test_ground_truth_aligns_the_scans(tmp_path):
    write_boreas(tmp_path)
    ds = BoreasDataset(BoreasParams(sequences=(SEQ,)), data_root=tmp_path)
    split_file = tmp_path / "b.toml"
    split_file.write_text(f'[dataset]\nname = "boreas"\nsequences = ["{SEQ}"]\n[protocol]\nname = "consecutive"\n')
    specs = Split(str(split_file), data_root=tmp_path).pairs()
    assert [s.pair_id for s in specs] == [f"{SEQ}/{k:06d}-{k + 1:06d}" for k in range(4)]
    for spec in specs:
        target, source = ds.load(SEQ, spec.target_frame), ds.load(SEQ, spec.source_frame)
        # scan k sees world[k:], so source point m is target point m + 1 once moved by T_gt
        moved = se3.apply(spec.T_gt, source.points.astype(np.float64))
        np.testing.assert_allclose(moved, target.points[1:], atol=2e-3)
    cloud = ds.load(SEQ, 0)
    assert set(cloud.attrs) == {"intensity", "ring", "time"} and cloud.points.dtype == np.float32
    assert np.abs(ds.poses(SEQ)[0][:3, 3]).max() == 0  # world = ENU at the first position


def test_missing_scans_are_skipped_with_one_warning(tmp_path):
    write_boreas(tmp_path, frames=5, skip_scan=2)
    split_file = tmp_path / "b.toml"
    split_file.write_text(f'[dataset]\nname = "boreas"\nsequences = ["{SEQ}"]\n')
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pairs = [(s.target_frame, s.source_frame) for s in Split(str(split_file), data_root=tmp_path).pairs()]
    assert pairs == [(0, 1), (3, 4)]
    assert sum(issubclass(w.category, DataWarning) for w in caught) == 1


def test_builtin_weather_splits_name_the_paper_sequences():
    from regbench.split import read_split_file

    expected = {"boreas-sunny": "boreas-2021-06-17-17-52", "boreas-night": "boreas-2021-09-14-20-00",
                "boreas-rain": "boreas-2021-04-29-15-55", "boreas-snow": "boreas-2021-01-26-11-22"}
    for name, seq in expected.items():
        for variant in (name, f"{name}-synthetic"):
            _, raw = read_split_file(variant)
            assert raw["dataset"] == {"name": "boreas", "sequences": [seq]}
        assert read_split_file(f"{name}-synthetic")[1]["perturb"][0] == {"name": "se3", "mode": "same-scan"}


@pytest.mark.parametrize("damage, needle", [
    (lambda s: (s / "applanix" / "lidar_poses.csv").unlink(), "pose file not found"),
    (lambda s: (s / "applanix" / "lidar_poses.csv").write_text("time,x,y\n1,2,3\n"), "unexpected header"),
    (lambda s: (s / "applanix" / "lidar_poses.csv").write_text(boreas.HEADER + "\n1,2,3\n"),
     r"lidar_poses.csv:2: 3 finite numbers, expected 13"),
    (lambda s: (s / "applanix" / "lidar_poses.csv").write_text(boreas.HEADER + "\n"), "has no rows"),
    (lambda s: [p.unlink() for p in (s / "lidar").glob("*.bin")], "no LiDAR scans with a pose row"),
])
def test_corrupt_files_are_clear_errors(tmp_path, damage, needle):
    write_boreas(tmp_path)
    damage(tmp_path / SEQ)
    ds = BoreasDataset(BoreasParams(sequences=(SEQ,)), data_root=tmp_path)
    with pytest.raises(DataError, match=needle):
        ds.frame_ids(SEQ)


def test_truncated_scan_and_missing_sequence(tmp_path):
    write_boreas(tmp_path)
    scan = sorted((tmp_path / SEQ / "lidar").glob("*.bin"))[1]
    scan.write_bytes(scan.read_bytes()[:-8])
    ds = BoreasDataset(BoreasParams(sequences=(SEQ,)), data_root=tmp_path)
    with pytest.raises(DataError, match="not a multiple of 24"):
        ds.load(SEQ, 1)
    with pytest.raises(DataError, match="missing folder .*boreas-2021-01-26-11-22") as info:
        BoreasDataset(BoreasParams(sequences=("boreas-2021-01-26-11-22",)), data_root=tmp_path).frame_ids(
            "boreas-2021-01-26-11-22")
    assert "applanix/lidar_poses.csv" in str(info.value)
    report = BoreasDataset.check(tmp_path)
    assert any("corrupt scan" in p for p in report.problems)
