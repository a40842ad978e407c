"""Shared fixtures: small KITTI-layout folders written by the tests, and the shared real KITTI slice."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from regbench import se3
from regbench.datasets import kitti

SHARED_KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti"
TR = se3.make_T(np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]), [0.01, -0.05, -0.3])


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep every test's simulator cache away from the user's (one cache per test session)."""
    monkeypatch.setenv("REGBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(autouse=True)
def _isolated_registries():
    """Plugins a test registers in this process (a --plugin file run through CliRunner, say) end with the test:
    a plugin metric left registered would add its column to every later run in the session."""
    from regbench.registry import _REGISTRIES

    saved = [(r._builtins.copy(), r._classes.copy(), r._entry_points_loaded) for r in _REGISTRIES]
    yield
    for registry, (builtins, classes, loaded) in zip(_REGISTRIES, saved):
        registry._builtins, registry._classes, registry._entry_points_loaded = builtins, classes, loaded


def missing(requirement: str, what: str) -> None:
    """Skip the test for lack of ``what``, or fail it where CI requires it (the variable ``requirement`` is 1)."""
    if os.environ.get(requirement) == "1":
        pytest.fail(f"{requirement}=1 but {what}")
    pytest.skip(what)


@pytest.fixture(scope="session")
def shared_kitti() -> Path:
    if not SHARED_KITTI.is_dir():
        missing("REGBENCH_REQUIRE_SHARED_DATA", f"the shared KITTI slice is missing at {SHARED_KITTI}")
    return SHARED_KITTI


def structured_scene(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points on a ground plane and a few walls: enough structure for ICP, cheap to make."""
    k = n // 4
    ground = np.c_[rng.uniform(-30, 30, (k, 2)), np.full(k, -1.7)]
    wall_x = np.c_[np.full(k, 12.0), rng.uniform(-20, 20, k), rng.uniform(-1.7, 4, k)]
    wall_y = np.c_[rng.uniform(-10, 25, k), np.full(k, -9.0), rng.uniform(-1.7, 3, k)]
    box = np.c_[rng.uniform(4, 6, n - 3 * k), rng.uniform(3, 5, n - 3 * k), rng.uniform(-1.7, 0, n - 3 * k)]
    return np.concatenate([ground, wall_x, wall_y, box]).astype(np.float32)


def write_kitti(root: Path, seq: str = "00", frames: int = 6, step_m: float = 0.5, seed: int = 0) -> np.ndarray:
    """A tiny KITTI-layout sequence of one static scene seen from a sensor moving along x; returns LiDAR poses.
    Frame k has 4000 - k points, so a test method can tell the frames apart."""
    rng = np.random.default_rng(seed)
    world = structured_scene(rng, 4000)
    lidar_poses = np.stack([se3.make_T(se3.rot_z(0.01 * k), [step_m * k, 0.02 * k, 0.0]) for k in range(frames)])
    scan_dir = root / "sequences" / seq / "velodyne"
    scan_dir.mkdir(parents=True, exist_ok=True)
    for k, W in enumerate(lidar_poses):
        points = se3.apply(se3.inv(W), world[k:])
        kitti.write_bin(scan_dir / f"{k:06d}.bin", points, rng.uniform(0, 1, len(points)))
    (root / "poses").mkdir(exist_ok=True)
    kitti.write_poses(root / "poses" / f"{seq}.txt", TR[None] @ lidar_poses @ se3.inv(TR)[None])
    kitti.write_calib_tr(root / "sequences" / seq / "calib.txt", TR)
    return lidar_poses


def wait_for_pairs(db: Path, at_least: int, timeout_s: float = 60.0) -> int:
    """Poll a run's store until it holds ``at_least`` pairs (or the time is up); returns the count seen."""
    import sqlite3
    import time

    deadline, done = time.monotonic() + timeout_s, 0
    while time.monotonic() < deadline and done < at_least:
        time.sleep(0.1)
        if db.exists():
            try:
                with sqlite3.connect(db, timeout=1) as con:
                    done = con.execute("SELECT count(*) FROM pairs").fetchone()[0]
            except sqlite3.OperationalError:
                pass
    return done


def write_split(path: Path, perturb: str = "", dataset: str = 'name = "kitti"\nsequences = ["00"]') -> Path:
    path.write_text(f'description = "test split"\n[dataset]\n{dataset}\n[protocol]\nname = "consecutive"\n{perturb}')
    return path


@pytest.fixture
def tiny_kitti(tmp_path) -> tuple[Path, Path, np.ndarray]:
    """(data root, split file, LiDAR poses) of a 6-frame synthetic KITTI-layout sequence."""
    root = tmp_path / "kitti"
    poses = write_kitti(root)
    return root, write_split(tmp_path / "tiny.toml"), poses
