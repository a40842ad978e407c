"""The runner and pool: results, failures isolated per pair, determinism across workers, resume after kill -9."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench import se3
from regbench.engine.pool import LocalPool
from regbench.engine.runner import RunOptions, run
from regbench.engine.worker import THREAD_VARS, PairEvaluator
from regbench.errors import RegbenchError
from regbench.metrics.pose_error import pair_errors
from regbench.recipe import Recipe
from regbench.runs.store import matrices, read_run
from regbench.split import Split

from .conftest import wait_for_pairs, write_split

FAULTY = str(Path(__file__).parent / "plugins" / "faulty.py")
EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _opts(root, split, tmp_path, **kw) -> RunOptions:
    base = dict(method="identity", split=str(split), data_root=str(root), out=tmp_path / "run", threads=1)
    base.update(kw)
    return RunOptions.make(**base)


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
    # 5 s: the four quick pairs must not time out on a loaded machine either
    result = run(_opts(root, split, tmp_path, method="test-hang", plugins=[FAULTY], timeout_s=5.0))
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


def test_methods_drawing_from_global_random_state_do_not_depend_on_worker_count(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    probe = str(Path(__file__).parent / "plugins" / "probe.py")
    est = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        run(_opts(root, split, tmp_path, method="test-random", plugins=[probe], workers=workers, out=out, limit=4))
        est[workers] = matrices(read_run(out)[1].set_index("pair_id").sort_index(), "est")
    np.testing.assert_array_equal(est[1], est[2])
    assert len({tuple(T[:3, 3]) for T in est[1]}) == 4  # and each pair has a stream of its own


def test_rerun_without_resume_is_refused_and_resume_skips_done_pairs(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run(_opts(root, split, tmp_path, limit=2))
    with pytest.raises(RegbenchError, match="--resume"):
        run(_opts(root, split, tmp_path))
    result = run(_opts(root, split, tmp_path, resume=True))
    assert (result.new_pairs, result.skipped_pairs) == (3, 2)
    with pytest.raises(RegbenchError, match="another method, split, config, weights or seed"):
        run(_opts(root, split, tmp_path, resume=True, seed=3))


def test_kill_9_mid_run_loses_and_duplicates_nothing(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "regbench.cli", "run", "--method", "test-segfault", "--plugin", FAULTY,
           "-o", "sleep_s=0.4", "-o", "on_points=0", "--split", str(split), "--data-root", str(root), "--out", str(out),
           "--threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    done = wait_for_pairs(out / "results.sqlite", 2)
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


def test_bad_pool_options_leave_no_run_folder(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    from click.testing import CliRunner

    from regbench.cli import main

    result = CliRunner().invoke(main, ["run", "-m", "identity", "--split", str(split), "--data-root", str(root),
                                       "--out", str(tmp_path / "run"), "--timeout", "-1"])
    assert result.exit_code == 2 and "error: --timeout must be a finite number in (0, " in result.output, result.output
    with pytest.raises(ValueError):  # the library refuses it too, before making the folder
        run(_opts(root, split, tmp_path, timeout_s=-1))
    assert not (tmp_path / "run").exists()  # else a later `regbench report runs/*` meets an empty store


def test_a_worker_that_dies_while_idle_fails_one_pair_and_the_run_goes_on(tiny_kitti):
    root, split, _ = tiny_kitti
    specs = Split(str(split), {}, root).pairs()
    recipe = Recipe("identity", {}, str(split), {}, 0, data_root=str(root))
    with LocalPool(recipe, workers=1, timeout_s=60) as pool:
        worker = pool.start().pool[0]
        assert worker.conn.poll(60), "the worker never said it was ready"
        worker.process.kill()  # e.g. the OOM killer, between pairs: the parent's next send meets a closed pipe
        worker.process.join()
        rows = list(pool.imap(specs))
    assert sorted(r.pair_id for r in rows) == sorted(s.pair_id for s in specs)
    failed = [r for r in rows if r.status == "failed"]
    assert len(failed) == 1 and "SIGKILL" in failed[0].error


def test_no_pair_left_means_no_wait_for_starting_workers(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    recipe = Recipe("test-nostart", {}, str(split), {}, 0, plugins=[FAULTY], data_root=str(root))
    with LocalPool(recipe, workers=2) as pool:
        assert list(pool.start().imap([])) == []  # a resumed, finished run: nothing for the workers to do
    with pytest.raises(RegbenchError, match="RuntimeError: no device"):  # with pairs to do, their failure stops it
        run(_opts(root, split, tmp_path, method="test-nostart", plugins=[FAULTY]))


def test_the_timeout_is_the_methods_time_not_the_pairs_reading(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    # reading and registering (3 s each) together outlast the timeout (5 s), each alone is well inside it
    slow = dict(method="test-segfault", plugins=[FAULTY], limit=1, method_overrides={"sleep_s": "3", "on_points": "0"})
    result = run(_opts(root, split, tmp_path, perturb=["test-slow-load:sleep_s=3"], timeout_s=5.0, **slow))
    df = read_run(result.run_dir)[1]
    assert (df["status"] == "ok").all(), df["error"].tolist()
    result = run(_opts(root, split, tmp_path, perturb=["test-slow-load:sleep_s=600"], timeout_s=2.0,
                       out=tmp_path / "hung", **slow))
    assert read_run(result.run_dir)[1]["error"].iloc[0].startswith("timeout")  # a hung read is still bounded


def test_a_pair_listed_twice_is_refused_before_any_work(tiny_kitti, tmp_path):
    from regbench.datasets import pairlist

    root, split, _ = tiny_kitti
    entries = Split(str(split), {}, root).entries()
    listed = tmp_path / "dup.pairs"
    pairlist.write(listed, [*entries, entries[-1]])
    opts = _opts(root, split, tmp_path, split_overrides={"protocol": "pair-list", "path": str(listed)})
    with pytest.raises(RegbenchError, match="lists pair 00/000004-000005 more than once"):
        run(opts)
    assert not (tmp_path / "run").exists()  # no pair was run, and a run that stored nothing leaves nothing


def test_a_failed_start_keeps_an_existing_run_folder(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run(_opts(root, split, tmp_path, limit=2))
    with pytest.raises(RegbenchError):
        run(_opts(root, split, tmp_path, resume=True, split_overrides={"stride": "9"}))
    assert len(read_run(tmp_path / "run")[1]) == 2


def test_a_resume_keeps_the_history_of_its_sessions(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run(_opts(root, split, tmp_path, limit=2, command=["first"]))
    run(_opts(root, split, tmp_path, resume=True, command=["second"]))
    meta = read_run(tmp_path / "run")[0]
    assert [s["command"] for s in meta["sessions"]] == [["first"], ["second"]]
    assert [s["pairs_done_before"] for s in meta["sessions"]] == [0, 2]
    assert meta["device"] == "cpu" and meta["command"] == ["second"]


GUESS_PLUGIN = """
from dataclasses import replace

import numpy as np

from regbench import se3
from regbench.core import Estimate
from regbench.methods import Method
from regbench.perturbations.base import Perturbation

E = se3.make_T(se3.rot_z(0.3), [1.0, -2.0, 0.5])  # how wrong the initial guess is, in the target frame
M = se3.make_T(se3.rot_x(0.2), [0.0, 0.4, 0.0])  # what the method answers


class Guess(Perturbation):
    name = "test-guess"

    def apply(self, pair, rng):
        return replace(pair, T_init=E @ pair.T_gt)


class Fixed(Method):
    name = "test-fixed"

    def register(self, source, target):
        return Estimate(M, {"source_mean": source.astype(np.float64).mean(axis=0).tolist()})


class Broken(Method):
    name = "test-broken"

    def register(self, source, target):
        raise RuntimeError("no convergence")
"""


def test_an_initial_guess_moves_the_source_and_is_composed_after_it(tiny_kitti, tmp_path, monkeypatch):
    """A split's T_init: the method sees the source moved by it, T = T_method @ T_init, and a failure is scored
    at T_init (not at the identity)."""
    root, split, _ = tiny_kitti
    plugin = tmp_path / "guess.py"
    plugin.write_text(textwrap.dedent(GUESS_PLUGIN))
    for var in THREAD_VARS:  # PairEvaluator caps the thread pools of the process it runs in
        monkeypatch.setenv(var, os.environ.get(var, "1"))
    torch_threads = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
    spec = Split(str(split), {}, root).pairs()[1]
    rows = {}
    try:
        for method in ("test-fixed", "test-broken"):
            recipe = Recipe(method, {}, str(split), {}, 0, perturb=["test-guess"], plugins=[str(plugin)],
                            data_root=str(root))
            rows[method] = PairEvaluator(recipe).evaluate(spec).values()  # the row the store gets
    finally:
        if torch_threads is not None:
            sys.modules["torch"].set_num_threads(torch_threads)
    guess = sys.modules["regbench_plugin_guess"]
    T_init = guess.E @ spec.T_gt
    source = Split(str(split), {}, root).load_pair(spec, np.random.default_rng(0)).source.points
    fixed, broken = rows["test-fixed"], rows["test-broken"]
    np.testing.assert_allclose(fixed["info"]["source_mean"], se3.apply(T_init, source.astype(np.float64)).mean(axis=0),
                               atol=1e-4)
    est = se3.from_3x4_row([fixed[f"est_{k}"] for k in range(12)])
    np.testing.assert_allclose(est, guess.M @ T_init, atol=1e-12)
    assert not np.allclose(est, T_init @ guess.M, atol=1e-3)
    assert fixed["rte_m"] == pytest.approx(float(pair_errors(guess.M @ T_init, spec.T_gt)["rte_m"]))
    assert broken["status"] == "failed" and "no convergence" in broken["error"]
    np.testing.assert_allclose(se3.from_3x4_row([broken[f"est_{k}"] for k in range(12)]), T_init, atol=1e-12)
    assert broken["rre_deg"] == pytest.approx(np.degrees(0.3))  # E's rotation: the guess's error, not the motion's


def test_method_facts_that_are_not_json_are_stored_as_text(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    plugin = tmp_path / "odd.py"
    plugin.write_text("import numpy as np\nfrom regbench.core import Estimate\nfrom regbench.methods import Method\n"
                      "class Odd(Method):\n    name = 'test-odd'\n"
                      "    def register(self, s, t):\n"
                      "        return Estimate(np.eye(4), {'array': np.arange(3), 'obj': object(), 'f': lambda: 0})\n")
    result = run(_opts(root, split, tmp_path, method="test-odd", plugins=[str(plugin)], limit=1))
    _, df = read_run(result.run_dir)
    assert df["status"].iloc[0] == "ok"
    info = json.loads(df["info"].iloc[0])
    assert info["array"] == [0, 1, 2] and info["obj"].startswith("<object")


def test_the_recipe_hash_is_the_run_identity_and_a_label_leaves_it_alone(tiny_kitti, tmp_path):
    """The fingerprint is the hash run folders have always carried (method, resolved method config, resolved split,
    seed), so existing runs still resume; a label names a variant without changing it."""
    import hashlib
    import json

    from regbench import config as cfg

    root, split, _ = tiny_kitti
    plain = Recipe("icp", {"max_iterations": "7"}, str(split), {"stride": "1"}, 3, data_root=str(root))
    method, resolved = plain.build_method(), plain.build_split()
    expected = hashlib.sha256(json.dumps({"method": "icp", "method_config": cfg.as_dict(method.config),
                                          "split": resolved.resolved(), "seed": 3}, sort_keys=True).encode())
    assert plain.fingerprint(method, resolved)[0] == expected.hexdigest()[:12]
    assert plain.with_(label="tuned").fingerprint(method, resolved) == plain.fingerprint(method, resolved)
    assert plain.with_(seed=4).fingerprint(method, resolved)[0] != expected.hexdigest()[:12]
    result = run(RunOptions(plain.with_(method="identity", method_overrides={}, label="baseline"), limit=1,
                            out=tmp_path / "labelled"))
    assert result.summary["meta"]["label"] == "baseline"
    assert "label" not in run(RunOptions(plain.with_(method="identity", method_overrides={}), limit=1,
                                         out=tmp_path / "plain")).summary["meta"]


AFFINITY = str(Path(__file__).parent / "plugins" / "affinity.py")


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs Linux and at least 2 CPUs")
def test_a_worker_is_held_to_its_threads_cpus_and_workers_share_them_out(tiny_kitti, tmp_path):
    # Open3D's TBB sizes its pool from the affinity and ignores OMP_NUM_THREADS: without the mask a --threads 1
    # worker ran ICP on every core, and its last digits depended on the machine's core count.
    root, split, _ = tiny_kitti
    available = len(os.sched_getaffinity(0))  # read before the run: it must not change the caller's own mask
    run(_opts(root, split, tmp_path, method="test-affinity", plugins=[AFFINITY], workers=2))
    cpus = [tuple(json.loads(info)["cpus"]) for info in read_run(tmp_path / "run")[1]["info"]]
    assert all(len(c) == 1 for c in cpus), cpus
    assert len(set(cpus)) == min(2, available), cpus  # the two workers were given different CPUs
    assert len(os.sched_getaffinity(0)) == available  # the user's own process is never pinned
    # A one-worker run starts at the share its PID picks (here the caller's, pytest's), not always at the first CPU:
    # concurrent runs on one machine used to pile up there.
    run(_opts(root, split, tmp_path, method="test-affinity", plugins=[AFFINITY], workers=1, out=tmp_path / "one"))
    allowed = sorted(os.sched_getaffinity(0))
    cpus = {tuple(json.loads(info)["cpus"]) for info in read_run(tmp_path / "one")[1]["info"]}
    assert cpus == {(allowed[os.getpid() % len(allowed)],)}, cpus
