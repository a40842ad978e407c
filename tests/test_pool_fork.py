"""Single-threaded workers are forked from a fork server that imported the heavy libraries once (regbench.engine.prefork);
the results are those of spawned workers, bit for bit, and a server unsafe to fork from is never used."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import regbench
from regbench.engine import prefork
from regbench.engine.runner import RunOptions, run
from regbench.runs.store import read_run

from .conftest import write_split

ORIGIN = str(Path(__file__).parent / "plugins" / "origin.py")

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="workers are forked on Linux only")


def _opts(root, split, out, **kw) -> RunOptions:
    base = dict(method="identity", split=str(split), data_root=str(root), out=out, threads=1)
    base.update(kw)
    return RunOptions.make(**base)


def _infos(out: Path) -> list[dict]:
    return [json.loads(info) for info in read_run(out)[1]["info"]]


def test_single_threaded_workers_are_forked_from_a_server_that_ran_one_thread(tiny_kitti, tmp_path, monkeypatch):
    root, split, _ = tiny_kitti
    prefork.start(1)  # as `regbench run` does first: the environment changes after it
    monkeypatch.setenv("REGBENCH_ORIGIN_PROBE", "set after the server started")
    run(_opts(root, split, tmp_path / "one", method="test-origin", plugins=[ORIGIN], workers=2, limit=3))
    for info in _infos(tmp_path / "one"):
        assert info["forked"] and info["ppid"] != os.getpid()  # the server's child, not this process's
        assert info["server_threads"] == 1  # nothing was running beside the thread that forked
        assert info["server_regbench"] == regbench.__file__  # the same regbench as this process (not an install)
        assert info["open3d_loaded"] and info["openblas"] == "1"
        # this process's environment when the worker started, as a spawned worker has it; not the server's
        assert info["probe_var"] == "set after the server started"
        assert info["pythonpath"] == os.environ.get("PYTHONPATH") and info["server_vars"] == []
    run(_opts(root, split, tmp_path / "two", method="test-origin", plugins=[ORIGIN], threads=2, limit=1))
    (info,) = _infos(tmp_path / "two")  # libraries must load with 2 threads a pool: a fresh interpreter
    assert not info["forked"] and info["ppid"] == os.getpid() and info["openblas"] == "2"


def test_forked_and_spawned_workers_give_the_same_results_bit_for_bit(tiny_kitti, tmp_path, monkeypatch):
    root, _, _ = tiny_kitti
    split = write_split(tmp_path / "noisy.toml", '[[perturb]]\nname = "gaussian"\nsigma = 0.05\non = "source"\n')
    frames = {}
    for how in ("forked", "spawned"):
        if how == "spawned":
            monkeypatch.setattr(prefork, "_disabled", "this test")
        out = tmp_path / how
        run(_opts(root, split, out, method="icp-p2l", workers=2, seed=3))
        frames[how] = read_run(out)[1].set_index("pair_id").sort_index()
    cols = [c for c in frames["forked"].columns if c.startswith(("est_", "rte", "rre"))]
    assert len(cols) > 12 and frames["forked"]["status"].eq("ok").all()
    pd.testing.assert_frame_equal(frames["forked"][cols], frames["spawned"][cols], check_exact=True)


def test_a_worker_refuses_a_server_that_imported_another_regbench_and_is_spawned(tiny_kitti, tmp_path,
                                                                                 monkeypatch):
    root, split, _ = tiny_kitti
    monkeypatch.setattr(prefork, "_disabled", None)
    monkeypatch.setattr(regbench, "__file__", "/elsewhere/regbench/__init__.py")  # as an install beside a checkout
    with pytest.warns(RuntimeWarning, match="spawned, not forked: the fork server imported"):
        run(_opts(root, split, tmp_path / "run", method="test-origin", plugins=[ORIGIN], limit=2))
    infos = _infos(tmp_path / "run")
    assert len(infos) == 2 and not any(info["forked"] for info in infos)
    assert not prefork.usable(1)  # and every later worker of this process is spawned


def _recorded_workers(monkeypatch) -> list:
    """Every pool worker made from now on (whichever thread makes it)."""
    from regbench.engine import pool as pool_module

    made, init = [], pool_module._Worker.__init__

    def record(self, *args, **kwargs):
        init(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(pool_module._Worker, "__init__", record)
    return made


def test_a_background_start_forks_the_workers_before_the_pairs_and_changes_no_result(tiny_kitti, monkeypatch):
    from regbench.engine.pool import LocalPool
    from regbench.recipe import Recipe

    root, split, _ = tiny_kitti
    recipe = Recipe("icp-p2l", {}, str(split), {}, 0, (), (), str(root))
    specs = recipe.build_split().pairs()[:3]
    made = _recorded_workers(monkeypatch)
    rows = {}
    for background in (True, False):
        with LocalPool(recipe, workers=2).start(at_most=3, background=background) as pool:
            if background:
                pool._forking.join(120)
                assert len(made) == 2 and all(w.forked for w in made)  # forked before imap was called
            rows[background] = {r.pair_id: r for r in pool.imap(specs)}
    assert len(made) == 4  # the background workers were used, not forked again
    for spec in specs:
        new, old = rows[True][spec.pair_id], rows[False][spec.pair_id]
        assert new.status == old.status == "ok"
        assert np.array_equal(new.T_est, old.T_est)
        untimed = [{k: v for k, v in r.scores.items() if k not in ("time_s", "mem_mb", "prep_s")} for r in (new, old)]
        assert json.dumps(untimed[0], sort_keys=True) == json.dumps(untimed[1], sort_keys=True)  # NaN equals NaN


def test_a_background_start_that_stops_short_is_completed_by_the_pairs(tiny_kitti, monkeypatch):
    from regbench.engine import pool as pool_module
    from regbench.engine.pool import LocalPool
    from regbench.recipe import Recipe

    root, split, _ = tiny_kitti
    recipe = Recipe("identity", {}, str(split), {}, 0, (), (), str(root))
    made, init = [], pool_module._Worker.__init__

    def second_fails(self, *args, in_background=False, **kwargs):
        if in_background and len(made) == 1:
            raise OSError("no fork for you")
        init(self, *args, in_background=in_background, **kwargs)
        made.append(self)

    monkeypatch.setattr(pool_module._Worker, "__init__", second_fails)
    with LocalPool(recipe, workers=2).start(background=True) as pool:
        pool._forking.join(120)
        rows = list(pool.imap(recipe.build_split().pairs()))
    assert len(rows) == 5 and {w.slot for w in made} == {0, 1} and len(made) == 2


@pytest.mark.parametrize("how", ["closed before the pairs", "nothing to do"])
def test_workers_forked_in_the_background_for_nothing_are_killed(tiny_kitti, monkeypatch, how):
    from regbench.engine.pool import LocalPool
    from regbench.recipe import Recipe

    root, split, _ = tiny_kitti
    made = _recorded_workers(monkeypatch)
    pool = LocalPool(Recipe("identity", {}, str(split), {}, 0, (), (), str(root)), workers=2)
    thread = pool.start(background=True)._forking
    if how == "nothing to do":  # a resumed run that is finished: its pairs are not waited for
        assert list(pool.imap([])) == []
    pool.close()
    thread.join(120)
    assert not thread.is_alive() and pool._forked == [] and pool.pool == []
    assert all(w.dead and not w.process.is_alive() for w in made)


@pytest.mark.parametrize("argv, starts", [
    (["run", "--method", "icp"], True), (["run", "--threads", "1"], True), (["run", "--threads=1"], True),
    (["run", "--threads", "2"], False), (["run", "--threads=4"], False), (["run", "--threads"], True),
    (["run", "--help"], False), (["run", "-h"], False), (["sweep", "grid.toml"], False), ([], False),
])
def test_the_command_line_starts_the_server_only_for_single_threaded_runs(monkeypatch, argv, starts):
    calls = []
    monkeypatch.setattr(prefork, "start", lambda threads=1: calls.append(threads))
    prefork.start_for_command_line(argv)
    assert calls == ([1] if starts else [])
