"""The runner and pool: results, failures isolated per pair, determinism across workers, resume after kill -9."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench import se3
from regbench.errors import RegbenchError
from regbench.runner import RunOptions, run
from regbench.store import matrices, read_run

from .conftest import write_split

FAULTY = str(Path(__file__).parent / "plugins" / "faulty.py")
EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _opts(root, split, tmp_path, **kw) -> RunOptions:
    base = dict(method="identity", split=str(split), data_root=str(root), out=tmp_path / "run", threads=1)
    base.update(kw)
    return RunOptions(**base)


def test_identity_run_scores_the_ground_truth(tiny_kitti, tmp_path):
    root, split, poses = tiny_kitti
    result = run(_opts(root, split, tmp_path))
    meta, df = read_run(result.run_dir)
    assert len(df) == 5 and (df["status"] == "ok").all()
    # independent ground truth: scan j into scan i
    expected = [se3.inv(poses[i]) @ poses[i + 1] for i in range(5)]
    np.testing.assert_allclose(matrices(df, "gt"), expected, atol=1e-6)
    np.testing.assert_allclose(df["rte_m"], [np.linalg.norm(T[:3, 3]) for T in expected], rtol=1e-6)
    csv = pd.read_csv(result.run_dir / "pairs.csv")
    assert list(csv.columns[:29]) == ["pair_id"] + [f"est_{k}" for k in range(12)] + \
        [f"gt_{k}" for k in range(12)] + ["rte_m", "rre_deg", "time_s", "status"]
    summary = json.loads((result.run_dir / "summary.json").read_text())
    assert summary["metrics"]["geotransformer"]["pairs"] == 5
    assert summary["meta"]["versions"]["numpy"] == np.__version__
    assert meta["git_revision"] and meta["threads"] == 1 and meta["seed"] == 0
    with sqlite3.connect(result.run_dir / "results.sqlite") as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


@pytest.mark.parametrize("method, message", [
    ("test-segfault", "SIGSEGV"),
    ("test-raise", "RuntimeError: solver diverged"),
    ("test-nan", "non-finite"),
    ("test-scale", "not rigid"),
])
def test_a_failing_method_fails_one_pair_and_the_run_goes_on(tiny_kitti, tmp_path, method, message):
    root, split, _ = tiny_kitti
    result = run(_opts(root, split, tmp_path, method=method, plugins=[FAULTY], workers=2))
    _, df = read_run(result.run_dir)
    assert len(df) == 5
    failed = df[df["status"] == "failed"]
    assert list(failed["pair_id"]) == ["00/000002-000003"]
    assert message in failed["error"].iloc[0]
    # a failed pair is scored at its initial guess (the identity): its errors equal the motion itself
    assert failed["rte_m"].iloc[0] == pytest.approx(np.linalg.norm(matrices(failed, "gt")[0][:3, 3]), rel=1e-6)
    assert result.summary["metrics"]["geotransformer"]["failed"] == 1


def test_a_hanging_method_times_out(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    start = time.monotonic()
    result = run(_opts(root, split, tmp_path, method="test-hang", plugins=[FAULTY], timeout_s=2.0))
    assert time.monotonic() - start < 60
    _, df = read_run(result.run_dir)
    assert len(df) == 5
    assert df.set_index("pair_id").loc["00/000002-000003", "error"].startswith("timeout")
    assert (df["status"] == "ok").sum() == 4


def test_results_do_not_depend_on_worker_count(tiny_kitti, tmp_path):
    root, _, _ = tiny_kitti
    split = write_split(tmp_path / "noisy.toml", '[[perturb]]\nname = "gaussian"\nsigma = 0.3\non = "source"\n')
    frames = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        run(_opts(root, split, tmp_path, method="centroid", plugins=[EXAMPLE], workers=workers, out=out, seed=7))
        frames[workers] = read_run(out)[1].set_index("pair_id")
    cols = [f"est_{k}" for k in range(12)] + ["rte_m", "rre_deg"]
    pd.testing.assert_frame_equal(frames[1][cols], frames[2][cols])
    other = tmp_path / "seed8"
    run(_opts(root, split, tmp_path, method="centroid", plugins=[EXAMPLE], out=other, seed=8))
    assert not np.allclose(read_run(other)[1].set_index("pair_id")[cols].to_numpy(), frames[1][cols].to_numpy())


def test_rerun_without_resume_is_refused_and_resume_skips_done_pairs(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run(_opts(root, split, tmp_path, limit=2))
    with pytest.raises(RegbenchError, match="--resume"):
        run(_opts(root, split, tmp_path))
    result = run(_opts(root, split, tmp_path, resume=True))
    assert (result.new_pairs, result.skipped_pairs) == (3, 2)
    with pytest.raises(RegbenchError, match="another method, split, config or seed"):
        run(_opts(root, split, tmp_path, resume=True, seed=3))


def test_kill_9_mid_run_loses_and_duplicates_nothing(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "regbench.cli", "run", "--method", "test-segfault", "--plugin", FAULTY,
           "-o", "sleep_s=0.4", "-o", "on_points=0", "--split", str(split), "--data-root", str(root), "--out", str(out),
           "--threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    db = out / "results.sqlite"
    deadline = time.monotonic() + 60
    done = 0
    while time.monotonic() < deadline and done < 2:
        time.sleep(0.1)
        if db.exists():
            try:
                with sqlite3.connect(db, timeout=1) as con:
                    done = con.execute("SELECT count(*) FROM pairs").fetchone()[0]
            except sqlite3.OperationalError:
                pass
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 2 <= done < 5, "the run finished before it could be killed; make pairs slower"
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    _, df = read_run(out)
    assert sorted(df["pair_id"]) == [f"00/{i:06d}-{i + 1:06d}" for i in range(5)]
    assert (df["status"] == "ok").all()


def test_workers_are_born_with_the_thread_limits(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    probe = str(Path(__file__).parent / "plugins" / "probe.py")
    result = run(_opts(root, split, tmp_path, method="test-probe", plugins=[probe], threads=3, limit=1))
    info = json.loads(read_run(result.run_dir)[1]["info"].iloc[0])
    assert info == {"openblas": "3", "threads": 3}



def test_run_provenance_follows_the_pairs(tiny_kitti, tmp_path):
    """A synthetic SE(3) replaces the dataset's ground truth; the run (and so every report) must say so."""
    root, _, _ = tiny_kitti
    split = write_split(tmp_path / "syn.toml", '[[perturb]]\nname = "se3"\n')
    result = run(_opts(root, split, tmp_path, limit=2))
    assert result.summary["meta"]["gt_provenance"] == "synthetic"
    assert read_run(result.run_dir)[0]["gt_provenance"] == "synthetic"  # what reports read
    assert set(read_run(result.run_dir)[1]["gt_provenance"]) == {"synthetic"}
