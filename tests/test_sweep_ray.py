"""The Ray engine on a local Ray instance (num_cpus=2, loopback, no dashboard), started once for this module:
results equal to the local engine's bit for bit, a killed worker's task retried, a hanging pair timed out."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pandas as pd
import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # before ray is imported: loopback only
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
ray = pytest.importorskip("ray")

from regbench.engine.local import LocalEngine  # noqa: E402
from regbench.engine.ray_engine import RayEngine  # noqa: E402
from regbench.runs.store import read_run  # noqa: E402
from regbench.sweep.driver import run_sweep  # noqa: E402
from regbench.sweep.grid import read_sweep  # noqa: E402

from .test_sweep import FAULTY, PLUGINS, write_sweep  # noqa: E402

TIMING = ["time_s", "mem_mb", "finished_at"]  # the only columns that may differ between two engines


@pytest.fixture(scope="module")
def local_ray():
    import psutil

    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, log_to_driver=False,
             configure_logging=False)
    assert ray.nodes()[0]["NodeManagerAddress"] == "127.0.0.1"
    try:
        yield
    finally:
        ray.shutdown()
        # nothing of Ray may outlive the tests (the machine is shared)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and _ray_children(psutil):
            time.sleep(0.2)
        assert not _ray_children(psutil), "Ray processes left behind"


def _ray_children(psutil) -> list:
    """Ray's processes among this one's children (raylet, gcs_server, workers, agents), still running (not the
    pool's fork server, which lives as long as this process and whose command line lists Ray's path too)."""
    alive = []
    for child in psutil.Process().children(recursive=True):
        try:
            cmdline = " ".join(child.cmdline())
            if child.status() != psutil.STATUS_ZOMBIE and "ray" in cmdline.lower() \
                    and "multiprocessing.forkserver" not in cmdline:
                alive.append(child)
        except psutil.NoSuchProcess:
            pass
    return alive


GRID = f"""
methods = ["icp-p2l", {{ name = "test-raise", label = "raises" }}]
plugins = ["{FAULTY}"]
[perturb.gaussian]
sigma = [0, 0.05]
on = "both"
"""


def _csv(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "pairs.csv", dtype=str).drop(columns=TIMING)


def test_ray_gives_the_local_engines_results_bit_for_bit(tiny_kitti, tmp_path, local_ray):
    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "grid.toml", root, split, GRID)
    local = run_sweep(read_sweep(path, out=tmp_path / "local"), LocalEngine(2))
    on_ray = run_sweep(read_sweep(path, out=tmp_path / "ray"), RayEngine(threads=1))
    shipped = run_sweep(read_sweep(path, out=tmp_path / "shipped"), RayEngine(threads=1, ship_data=True))
    assert [o.state for o in local] == [o.state for o in on_ray] == [o.state for o in shipped] == ["done"] * 4
    for a, b, c in zip(local, on_ray, shipped):
        assert a.run_dir.name == b.run_dir.name == c.run_dir.name
        expected = _csv(a.run_dir)
        assert len(expected) == 5
        pd.testing.assert_frame_equal(_csv(b.run_dir), expected)
        pd.testing.assert_frame_equal(_csv(c.run_dir), expected)
    # the failing method failed its one pair on every engine, with the same error text
    failed = read_run(on_ray[2].run_dir)[1]
    assert list(failed.loc[failed["status"] == "failed", "error"]) == ["RuntimeError: solver diverged"]
    assert ray.is_initialized()  # an instance the engine did not start is left running


def test_a_killed_ray_worker_is_retried(tiny_kitti, tmp_path, local_ray):
    root, split, _ = tiny_kitti
    marker = tmp_path / "died"
    body = f"""
methods = [{{ name = "test-die-once", config = {{ marker = "{marker}" }} }}]
plugins = ["{PLUGINS / 'die_once.py'}"]
"""
    path = write_sweep(tmp_path / "die.toml", root, split, body)
    [outcome] = run_sweep(read_sweep(path, out=tmp_path / "ray"), RayEngine())
    assert marker.exists()  # a worker process really was killed, on pair 2
    _, df = read_run(outcome.run_dir)
    assert len(df) == 5 and (df["status"] == "ok").all()  # and Ray ran that task again elsewhere
    # the local pool, for contrast, fails the pair whose worker died
    marker.unlink()
    [local] = run_sweep(read_sweep(path, out=tmp_path / "local"), LocalEngine(1))
    _, df = read_run(local.run_dir)
    assert list(df.loc[df["status"] == "failed", "error"]) == ["worker process killed by SIGKILL"]


def test_a_hanging_pair_times_out_on_ray_and_the_cell_goes_on(tiny_kitti, tmp_path, local_ray):
    root, split, _ = tiny_kitti
    body = f"""
timeout = 6
methods = ["test-hang"]
plugins = ["{FAULTY}"]
"""
    path = write_sweep(tmp_path / "hang.toml", root, split, body)
    [outcome] = run_sweep(read_sweep(path), RayEngine())
    _, df = read_run(outcome.run_dir)
    assert len(df) == 5
    failed = df[df["status"] == "failed"]
    assert list(failed["pair_id"]) == ["00/000002-000003"], failed[["pair_id", "error"]].to_string()
    assert "timeout" in failed["error"].iloc[0]


def test_the_command_runs_on_an_existing_cluster(tiny_kitti, tmp_path, local_ray):
    """`regbench sweep --engine ray --address ADDR` from another process, on the instance of this module."""
    import subprocess
    import sys

    root, split, _ = tiny_kitti
    path = write_sweep(tmp_path / "one.toml", root, split, 'methods = ["icp-p2l"]\nlimit = 3\n')
    address = ray.get_runtime_context().gcs_address
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # the cluster of this test is on the loopback
    done = subprocess.run([sys.executable, "-m", "regbench.cli", "sweep", str(path), "--engine", "ray",
                           "--address", address, "--out", str(tmp_path / "cells")],
                          capture_output=True, text=True, timeout=180, env=env)
    assert done.returncode == 0, done.stderr
    assert "1 of 1 cells finished" in done.stderr
    [local] = run_sweep(read_sweep(path, out=tmp_path / "local"), LocalEngine(1))
    pd.testing.assert_frame_equal(_csv(tmp_path / "cells" / local.run_dir.name), _csv(local.run_dir))
    assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2  # the driver left the cluster running


def test_a_method_is_built_once_per_worker_and_its_build_is_not_a_pairs_time(tiny_kitti, tmp_path, local_ray):
    """Warm actors: each builds the cell's method once (a model loads once per worker, not per pair), and a build
    slower than --timeout times out no pair (it runs under the start-up limit, as a call of its own)."""
    import json

    root, split, _ = tiny_kitti
    log = tmp_path / "builds.log"
    body = f"""
timeout = 2
methods = [{{ name = "test-slow-build", config = {{ log = "{log}", build_s = 3 }} }}]
plugins = ["{PLUGINS / 'slow_build.py'}"]
"""
    path = write_sweep(tmp_path / "slow.toml", root, split, body)
    [outcome] = run_sweep(read_sweep(path, out=tmp_path / "ray"), RayEngine())
    _, df = read_run(outcome.run_dir)
    assert len(df) == 5 and (df["status"] == "ok").all(), df[["pair_id", "error"]].to_string()
    builders = log.read_text().split()
    assert len(builders) == len(set(builders)) == 2  # one build in each of the 2 workers
    assert {str(json.loads(info)["pid"]) for info in df["info"]} == set(builders)


def test_a_method_that_cannot_be_built_in_time_fails_its_cell_alone(tiny_kitti, tmp_path, local_ray, monkeypatch):
    """Past the start-up limit (here 8 s, against a 60 s build) a worker hands its pairs back; after two such misses
    the cell fails with the reason, and the other cell runs (the limit covers a fresh worker's start too)."""
    from regbench.engine import ray_engine

    monkeypatch.setattr(ray_engine, "STARTUP_TIMEOUT_S", 8.0)
    root, split, _ = tiny_kitti
    body = f"""
methods = ["identity", {{ name = "test-slow-build", config = {{ log = "{tmp_path / 'b.log'}", build_s = 60 }} }}]
plugins = ["{PLUGINS / 'slow_build.py'}"]
"""
    path = write_sweep(tmp_path / "slow.toml", root, split, body)
    fast, slow = run_sweep(read_sweep(path, out=tmp_path / "ray"), RayEngine())
    assert slow.state == "failed" and "within 8 s (tried on 2)" in slow.error
    assert fast.state == "done"
    assert (read_run(fast.run_dir)[1]["status"] == "ok").all()


def test_a_pair_that_always_kills_its_worker_fails_alone(tiny_kitti, tmp_path, local_ray):
    """A segfault on every attempt: that pair fails once its retries are spent; the pairs queued behind it on the
    same worker (whose process died with it each time) still finish."""
    root, split, _ = tiny_kitti
    body = f"""
methods = [{{ name = "test-segfault", config = {{ sleep_s = 0.3 }} }}]
plugins = ["{FAULTY}"]
"""
    path = write_sweep(tmp_path / "segv.toml", root, split, body)
    [outcome] = run_sweep(read_sweep(path, out=tmp_path / "ray"), RayEngine())
    _, df = read_run(outcome.run_dir)
    assert len(df) == 5
    failed = df[df["status"] == "failed"]
    assert list(failed["pair_id"]) == ["00/000002-000003"], df[["pair_id", "status", "error"]].to_string()
    assert "also in 3 retries" in failed["error"].iloc[0]
