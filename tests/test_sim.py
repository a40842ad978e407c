"""The built-in LiDAR simulator: scans, poses, moving agents, the KITTI-layout cache and its safety."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from regbench import se3
from regbench.config import build
from regbench.datasets.sim import SimDataset, SimParams
from regbench.datasets.sim.generate import DONE, SIM_VERSION, TR_VELO_TO_CAM, build_world, params_root
from regbench.datasets.sim.scene import StreetGrid, Terrain
from regbench.datasets.sim.sensor import BLOCK_HEIGHT_M, beam_elevations
from regbench.datasets.sim.trajectory import drive
from regbench.errors import ConfigError, DataError

SMALL = dict(frames=6, beams=32, azimuth_step_deg=0.4)
TINY = dict(frames=3, beams=16, azimuth_step_deg=1.0)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """Every test gets its own cache; nothing is written under ~/.cache."""
    monkeypatch.setenv("REGBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("shared-cache")


@pytest.fixture(scope="module")
def full(cache_dir) -> SimDataset:
    """Two frames at the real sensor's resolution (64 beams, 0.17 degree steps), moving agents on."""
    data = SimDataset(SimParams(frames=2), data_root=cache_dir)
    data.prepare()
    return data


@pytest.fixture(scope="module")
def static_small(cache_dir) -> SimDataset:
    data = SimDataset(SimParams(**SMALL, dynamic=False), data_root=cache_dir)
    data.prepare()
    return data


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _elevation_deg(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))


@pytest.mark.parametrize("overrides", [
    {"frames": 1}, {"subset": "val"}, {"sequences": 0}, {"seed": -1}, {"beams": 1},
    {"max_range_m": 0.0}, {"azimuth_step_deg": 0.0}, {"frames": 2.5}, {"dynamic": "yes"},
])
def test_bad_params_raise_config_error(overrides):
    with pytest.raises(ConfigError, match="invalid sim parameters"):
        SimParams(**overrides)


def test_params_from_command_line_overrides():
    params = build(SimParams, {"frames": "7", "subset": "train", "dynamic": "false"})
    assert (params.frames, params.subset, params.dynamic) == (7, "train", False)
    with pytest.raises(ConfigError):
        build(SimParams, {"frames": "1"})


def test_full_resolution_scans_look_like_kitti(full):
    assert full.sequences() == ["00"] and full.frame_ids("00") == [0, 1]
    for frame in full.frame_ids("00"):
        cloud = full.load("00", frame)
        points, intensity = cloud.points, cloud.attrs["intensity"]
        assert points.dtype == np.float32 and intensity.dtype == np.float32
        assert 100_000 <= len(cloud) <= 135_552
        off, beam = _nearest_beam(points, 64)
        assert off.max() < 0.01  # every point lies on one of the HDL-64E's lasers, seen from that laser
        assert beam.min() == 0 and (beam == 63).sum() > 100  # both ends of the fan return something
        rng = np.linalg.norm(points, axis=1)
        assert rng.max() <= 80.0 and (rng > 60.0).sum() > 100
        assert 0.0 <= intensity.min() and intensity.max() <= 1.0 and intensity.std() > 0.02
        near_ground = points[(np.hypot(points[:, 0], points[:, 1]) < 8.0) & (points[:, 2] < -1.0)]
        assert len(near_ground) > 1000
        assert abs(np.median(near_ground[:, 2]) + 1.73) < 0.1


def _nearest_beam(points: np.ndarray, beams: int) -> tuple[np.ndarray, np.ndarray]:
    """Per point: its angular distance (deg) to the nearest laser and that laser's index, the elevation seen from
    the laser's own block origin (each block fires from its height in the head, BLOCK_HEIGHT_M)."""
    table = beam_elevations(beams)
    upper = np.arange(beams) < beams // 2
    best, which = np.full(len(points), np.inf), np.zeros(len(points), int)
    for in_block, height in ((upper, BLOCK_HEIGHT_M[0]), (~upper, BLOCK_HEIGHT_M[1])):
        e = _elevation_deg(points - np.array([0.0, 0.0, height], np.float32))
        d = np.abs(e[:, None] - table[in_block][None])
        k = d.argmin(axis=1)
        closer = d[np.arange(len(points)), k] < best
        best[closer] = d[np.arange(len(points)), k][closer]
        which[closer] = np.flatnonzero(in_block)[k[closer]]
    return best, which


def test_beams_sit_at_the_configured_elevations(static_small):
    points = static_small.load("00", 0).points
    off, _ = _nearest_beam(points, 32)
    assert off.max() < 0.01
    spacing = -np.diff(beam_elevations(64))
    assert abs(spacing[:31].mean() - 1 / 3) < 0.01 and abs(spacing[32:].mean() - 0.52) < 0.02  # HDL-64E blocks


def test_consecutive_poses_follow_the_speed_range(static_small):
    poses = static_small.poses("00")
    assert poses.shape == (6, 4, 4) and poses.dtype == np.float64
    assert max(se3.rigidity_error(T) for T in poses) < 1e-6
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert steps.min() >= 0.39 and steps.max() <= 1.21


def test_long_drives_turn_and_vary_speed():
    rng = np.random.default_rng(3)
    grid, terrain = StreetGrid.random(rng, 600.0), Terrain.random(rng)
    trajectory = drive(grid, terrain, 1200, rng, bound=300.0)
    assert 4.0 <= trajectory.speeds.min() and trajectory.speeds.max() <= 12.0
    assert np.ptp(trajectory.speeds) > 3.0
    yaw = np.unwrap(np.arctan2(trajectory.poses[:, 1, 0], trajectory.poses[:, 0, 0]))
    assert np.abs(np.diff(yaw)).sum() > np.radians(80)  # at least one turn at a crossing
    xy = trajectory.poses[:, :2, 3]
    ground = trajectory.poses[:, 2, 3] - terrain.height(xy[:, 0], xy[:, 1])
    assert np.allclose(ground, 1.73, atol=0.01)  # follows the relief


def test_poses_survive_the_kitti_round_trip(static_small):
    world = build_world(static_small.params, 0)
    assert np.allclose(static_small.poses("00"), world.trajectory.poses, atol=1e-6)
    calib = (static_small.root / "sequences" / "00" / "calib.txt").read_text()
    assert calib.startswith("Tr:") and np.allclose(TR_VELO_TO_CAM[:3, :3], [[0, -1, 0], [0, 0, -1], [1, 0, 0]])


def test_ground_truth_overlays_scans_and_identity_does_not(static_small):
    poses = static_small.poses("00")
    first, last = static_small.load("00", 0).points, static_small.load("00", 5).points
    tree = cKDTree(first[first[:, 2] > -1.2])  # off the ground: ground rings look alike from any pose
    moving = last[(last[:, 2] > -1.2) & (np.linalg.norm(last, axis=1) < 40.0)]
    gt = tree.query(se3.apply(se3.inv(poses[0]) @ poses[5], moving))[0]
    identity = tree.query(moving)[0]
    assert np.median(gt) < 0.12
    assert np.percentile(identity, 75) > 4 * np.percentile(gt, 75)


def test_agents_move_and_show_up_in_scans(full, cache_dir):
    world = build_world(full.params, 0)
    agents = world.scene.agents
    assert agents is not None and len(agents) > 20
    step = np.linalg.norm(agents.transforms(0.5)[:, :2, 3] - agents.transforms(0.0)[:, :2, 3], axis=1)
    step = step[step < 50]  # leave out the few that wrapped around the edge of the scene
    assert step.max() > 3.0 and np.median(step) > 0.3
    labels = np.fromfile(full.root / "sequences" / "00" / "labels" / "000000.label", dtype=np.uint32)
    assert len(labels) == len(full.load("00", 0))
    assert np.isin(labels & 0xFFFF, [252, 254]).any() and (labels >> 16).max() > 0

    still = SimDataset(SimParams(frames=2, dynamic=False), data_root=cache_dir)
    assert build_world(still.params, 0).scene.agents is None
    a, b = full.load("00", 1).points, still.load("00", 1).points
    assert len(a) != len(b) or not np.array_equal(a, b)
    labels = np.fromfile(still.root / "sequences" / "00" / "labels" / "000001.label", dtype=np.uint32)
    assert not np.isin(labels & 0xFFFF, [252, 254]).any()


def test_generation_is_deterministic_and_seeded(tmp_path):
    one = SimDataset(SimParams(**TINY), data_root=tmp_path / "a")
    two = SimDataset(SimParams(**TINY), data_root=tmp_path / "b")
    other = SimDataset(SimParams(**TINY, seed=1), data_root=tmp_path / "c")
    for data in (one, two, other):
        data.prepare()
    files = _files(one.root)
    assert {"sequences/00/velodyne/000002.bin", "poses/00.txt", "sequences/00/DONE"} <= set(files)
    assert files == _files(two.root)
    assert files["sequences/00/velodyne/000000.bin"] != _files(other.root)["sequences/00/velodyne/000000.bin"]


def test_train_and_test_scenes_differ():
    test = SimDataset(SimParams(**TINY, sequences=2))
    train = SimDataset(SimParams(**TINY, sequences=2, subset="train"))
    assert test.root != train.root
    test_poses = [test.poses(s) for s in test.sequences()]
    train_poses = [train.poses(s) for s in train.sequences()]
    for a in test_poses:
        for b in train_poses:
            assert not np.allclose(a, b)
    assert not np.array_equal(test.load("00", 0).points[:1000], train.load("00", 0).points[:1000])
    assert build_world(test.params, 0).scene.triangle_count() != build_world(train.params, 0).scene.triangle_count()


def test_lazy_prepare_reports_progress_and_uses_the_env_cache(_cache):
    data = SimDataset(SimParams(**TINY, sequences=2))
    assert data.root == _cache / "sim" / f"v{SIM_VERSION}-{data.params.cache_key()}"
    assert data.poses("01").shape == (3, 4, 4)  # no prepare() call: the accessor generates
    calls = []
    SimDataset(SimParams(**TINY, sequences=3)).prepare(progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (6, 9) and calls[-1] == (9, 9) and len(calls) == 4  # two sequences were cached already
    manifest = json.loads((data.root / "sequences" / "00" / DONE).read_text())
    assert manifest["frames"] == 3 and len(manifest["points"]) == 3
    with pytest.raises(DataError, match="no sequence"):
        data.load("07", 0)


def test_parameters_change_the_cache_folder():
    base = SimParams(**TINY)
    roots = {params_root(p) for p in (base, SimParams(**{**TINY, "beams": 32}), SimParams(**TINY, dynamic=False))}
    assert len(roots) == 3
    assert params_root(base) == params_root(SimParams(**TINY, sequences=5))  # more sequences extend the cache


def test_interrupted_generation_is_regenerated():
    data = SimDataset(SimParams(**TINY))
    data.prepare()
    seq = data.root / "sequences" / "00"
    original = (seq / "velodyne" / "000001.bin").read_bytes()
    (seq / DONE).unlink()
    (seq / "velodyne" / "000001.bin").unlink()
    (seq / "velodyne" / "000002.bin").write_bytes(b"half")
    again = SimDataset(SimParams(**TINY))
    again.prepare()
    assert (seq / DONE).is_file() and (seq / "velodyne" / "000001.bin").read_bytes() == original
    assert len(again.load("00", 2)) > 1000
    assert not [p for p in seq.parent.iterdir() if p.name.startswith(".")]  # no temporary folders left


def test_concurrent_generation_does_not_corrupt_the_cache(tmp_path):
    code = ("import sys; from regbench.datasets.sim import SimDataset, SimParams; "
            "SimDataset(SimParams(frames=3, beams=16, azimuth_step_deg=1.0, sequences=2), data_root=sys.argv[1])"
            ".prepare()")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "shared")]) for _ in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    alone = SimDataset(SimParams(**TINY, sequences=2), data_root=tmp_path / "alone")
    alone.prepare()
    shared = SimDataset(SimParams(**TINY, sequences=2), data_root=tmp_path / "shared")
    assert _files(shared.root) == _files(alone.root)
