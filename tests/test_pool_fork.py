"""Single-threaded workers are forked from a fork server that imported the heavy libraries once (regbench.prefork);
the results are those of spawned workers, bit for bit, and a server unsafe to fork from is never used."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pandas as pd
import pytest

import regbench
from regbench import prefork
from regbench.runner import RunOptions, run
from regbench.store import read_run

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
