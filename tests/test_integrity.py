"""Run folders that cannot be corrupted, and hostile input that never gets past one line (issue 9).

Each test here fails without the fix it names: one owner per run folder, data fingerprints, failure kinds,
workers that die with their parent, read-only reports, abandoned simulator temporaries, split-file schema,
numbers in range, no more workers than pairs, a memory cap per worker, ``data check --deep``.
"""

from __future__ import annotations

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.datasets import kitti
from regbench.engine.pool import LocalPool
from regbench.engine.runner import RunOptions, run
from regbench.errors import DataWarning, RegbenchError
from regbench.recipe import Recipe
from regbench.runs.store import read_run
from regbench.split import Split, pair_seed

from .conftest import write_kitti

FAULTY = str(Path(__file__).parent / "plugins" / "faulty.py")
HOSTILE = str(Path(__file__).parent / "plugins" / "hostile.py")
PAIRS = [f"00/{i:06d}-{i + 1:06d}" for i in range(5)]


def _opts(root, split, out, **kw) -> RunOptions:
    base = dict(method="identity", split=str(split), data_root=str(root), out=out, threads=1)
    base.update(kw)
    return RunOptions.make(**base)


def _cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output  # stdout and stderr, interleaved


def _one_line_error(code: int, out: str, *needles: str) -> None:
    assert code == 2, out
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, out
    for needle in needles:
        assert needle in errors[0], out


def _slow_run_cmd(root, split, out, *extra: str) -> list[str]:
    return [sys.executable, "-m", "regbench.cli", "run", "--method", "test-segfault", "--plugin", FAULTY,
            "-o", "on_points=0", "--split", str(split), "--data-root", str(root), "--out", str(out),
            "--threads", "1", *extra]


def _stored(out: Path) -> int:
    """Pairs stored so far; read-only, so that polling never creates the file (an empty store is refused)."""
    try:
        with sqlite3.connect(f"{(out / 'results.sqlite').as_uri()}?mode=ro", uri=True, timeout=1) as con:
            return con.execute("SELECT count(*) FROM pairs").fetchone()[0]
    except sqlite3.Error:
        return 0


def _wait_for(predicate, timeout_s: float = 300.0, what: str = "condition") -> None:
    """Poll until ``predicate()``; the bound is for a machine under heavy load, not a speed requirement."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _descendants(pid: int) -> list[int]:
    """Children, grandchildren, ...: single-threaded workers are the fork server's children."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
            except OSError:
                continue
    out, todo = [], [pid]
    while todo:
        pid = todo.pop()
        children = [child for child, parent in parents.items() if parent == pid]
        out += children
        todo += children
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


# --- one owner per run folder -----------------------------------------------------------------------------------

def test_a_second_run_on_a_busy_folder_is_refused_with_the_owners_pid_and_kill_9_leaves_no_stale_lock(
        tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    first = subprocess.Popen(_slow_run_cmd(root, split, out, "-o", "sleep_s=0.5"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for(lambda: _stored(out) >= 1, what="the first run's first pair")
        # another config into the same folder: before, its rows ended up under the first run's metadata
        second = subprocess.run(_slow_run_cmd(root, split, out, "-o", "sleep_s=0.1", "--resume"),
                                capture_output=True, text=True, timeout=600)
        assert second.returncode == 2, second.stderr
        assert "Traceback" not in second.stderr
        line = [ln for ln in second.stderr.splitlines() if ln.startswith("error:")]
        assert len(line) == 1 and str(out) in line[0] and f"PID {first.pid}" in line[0], second.stderr
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    meta, df = read_run(out)
    assert [s["command"][-1] for s in meta["sessions"]] == ["sleep_s=0.5"]  # only the first run wrote here
    resumed = subprocess.run(_slow_run_cmd(root, split, out, "-o", "sleep_s=0.5", "--resume"), capture_output=True,
                             text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr  # the kernel dropped the killed owner's lock
    assert sorted(read_run(out)[1]["pair_id"]) == PAIRS


def test_the_next_owner_removes_what_a_killed_owner_was_writing(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out, limit=2))
    stray = [out / "pairs.csv.tmp99999", out / "summary.json.tmp99999"]
    for path in stray:
        path.write_text("half")
    run(_opts(root, split, out, resume=True))
    assert not any(p.exists() for p in stray)


# --- the data is part of the run identity -----------------------------------------------------------------------

def test_resume_over_other_data_is_refused(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out, limit=3))
    other = tmp_path / "other"
    write_kitti(other, seed=1)  # the same sequence name and frames, another scene and motion
    with pytest.raises(RegbenchError, match="computed from other data"):
        run(_opts(other, split, out, resume=True))
    rewritten = tmp_path / "rewritten"
    shutil.copytree(root, rewritten)
    scan = rewritten / "sequences" / "00" / "velodyne" / "000001.bin"
    points = kitti.read_bin(scan)
    kitti.write_bin(scan, points[:-10, :3], points[:-10, 3])  # same poses, one scan changed
    with pytest.raises(RegbenchError, match="computed from other data"):
        run(_opts(rewritten, split, out, resume=True))
    assert len(read_run(out)[1]) == 3  # nothing merged
    assert run(_opts(root, split, out, resume=True)).new_pairs == 2  # the same data still resumes


def test_a_folder_without_fingerprints_still_resumes_with_a_warning(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out, limit=2))
    with sqlite3.connect(out / "results.sqlite") as con:  # as an older regbench wrote it
        con.execute("UPDATE pairs SET data_hash = NULL, failure = NULL")
    with pytest.warns(DataWarning, match="predate data fingerprints"):
        result = run(_opts(root, split, out, resume=True))
    assert result.new_pairs == 3
    _, df = read_run(out)
    assert df["data_hash"].isna().sum() == 2 and df["data_hash"].notna().sum() == 3


def test_a_changed_thread_count_on_resume_is_warned_and_recorded(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out, limit=2))
    with pytest.warns(DataWarning, match="--threads 1, these with --threads 2"):
        run(_opts(root, split, out, resume=True, threads=2))
    assert [s["threads"] for s in read_run(out)[0]["sessions"]] == [1, 2]


# --- failures of the method, failures of the machine ------------------------------------------------------------

def test_a_worker_killed_from_outside_is_a_machine_failure_a_crash_is_the_methods(tiny_kitti):
    root, split, _ = tiny_kitti
    spec = Split(str(split), {}, root).pairs()[2]  # the pair test-hang hangs on and test-segfault crashes on
    recipe = Recipe("test-hang", {}, str(split), {}, 0, plugins=[FAULTY], data_root=str(root))
    with LocalPool(recipe, workers=1, timeout_s=120) as pool:
        pool.start()

        def kill_when_busy():
            _wait_for(lambda: pool.pool and pool.pool[0].started is not None, what="the worker to start the pair")
            time.sleep(0.3)
            os.kill(pool.pool[0].process.pid, signal.SIGKILL)  # as the OOM killer does

        killer = threading.Thread(target=kill_when_busy)
        killer.start()
        (row,) = list(pool.imap([spec]))
        killer.join()
    assert row.status == "failed" and "SIGKILL" in row.error and row.failure == "machine"
    recipe = Recipe("test-segfault", {}, str(split), {}, 0, plugins=[FAULTY], data_root=str(root))
    with LocalPool(recipe, workers=1, timeout_s=120) as pool:
        (row,) = list(pool.imap([spec]))
    assert "SIGSEGV" in row.error and row.failure == "method"


def test_resume_retries_the_machines_failures_and_retry_failed_every_failure(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    kw = dict(method="test-raise", plugins=[FAULTY])
    run(_opts(root, split, out, **kw))
    df = read_run(out)[1].set_index("pair_id")
    assert df.loc[PAIRS[2], "failure"] == "method" and df["failure"].drop(PAIRS[2]).isna().all()
    with sqlite3.connect(out / "results.sqlite") as con:  # pair 4 lost its worker to the OOM killer
        con.execute("UPDATE pairs SET status = 'failed', failure = 'machine', "
                    "error = 'worker process killed by SIGKILL' WHERE pair_id = ?", (PAIRS[4],))
        con.execute("UPDATE pairs SET status = 'failed', failure = NULL, "  # as an older regbench stored it
                    "error = 'worker process killed by SIGKILL' WHERE pair_id = ?", (PAIRS[3],))
    result = run(_opts(root, split, out, resume=True, **kw))
    assert result.new_pairs == 2  # both machine failures, not the method's
    df = read_run(out)[1].set_index("pair_id")
    assert df.loc[[PAIRS[3], PAIRS[4]], "status"].eq("ok").all() and df.loc[PAIRS[2], "status"] == "failed"
    before = df.loc[PAIRS[2], "finished_at"]
    assert run(_opts(root, split, out, resume=True, **kw)).new_pairs == 0
    result = run(_opts(root, split, out, resume=True, retry_failed=True, **kw))
    assert result.new_pairs == 1
    df = read_run(out)[1].set_index("pair_id")
    assert len(df) == 5 and df.loc[PAIRS[2], "finished_at"] > before
    assert read_run(out)[0]["sessions"][-1]["failed_pairs_retried"] == 1


def test_a_worker_killed_from_outside_while_starting_is_replaced(tiny_kitti):
    root, split, _ = tiny_kitti
    specs = Split(str(split), {}, root).pairs()[:2]
    recipe = Recipe("identity", {}, str(split), {}, 0, data_root=str(root))
    with LocalPool(recipe, workers=1, timeout_s=120) as pool:
        os.kill(pool.start().pool[0].process.pid, signal.SIGKILL)  # before it could say it is ready
        rows = list(pool.imap(specs))
    assert sorted(r.pair_id for r in rows) == PAIRS[:2] and all(r.status == "ok" for r in rows)
    assert pool.restarts == 1


# --- workers die with the main process --------------------------------------------------------------------------

@pytest.mark.parametrize("sig, threads", [(signal.SIGKILL, 1), (signal.SIGTERM, 1), (signal.SIGKILL, 2)])
def test_workers_die_with_the_main_process(tiny_kitti, tmp_path, sig, threads):
    # --threads 1: forked from the fork server (grandchildren); --threads 2: spawned (children)
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "regbench.cli", "run", "--method", "test-hang", "--plugin", FAULTY,
           "--split", str(split), "--data-root", str(root), "--out", str(out), "--threads", str(threads)]
    main_proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for(lambda: _stored(out) >= 2, what="two pairs stored (the worker is then on the long pair)")
        workers = _descendants(main_proc.pid)  # the fork server, its workers, the resource tracker
        assert len(workers) >= 2
        time.sleep(0.5)
        os.kill(main_proc.pid, sig)  # the main process only, not its group
        main_proc.wait(120)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(map(_alive, workers)):
            time.sleep(0.05)
        assert not any(map(_alive, workers)), "a worker outlived its parent"
    finally:
        try:
            os.killpg(main_proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


# --- stores: refused when damaged, read-only for reports --------------------------------------------------------

def test_an_empty_or_tableless_store_is_refused_not_restarted(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    for content in (b"", None):
        out = tmp_path / ("empty" if content == b"" else "tableless")
        out.mkdir()
        db = out / "results.sqlite"
        if content is None:
            with sqlite3.connect(db) as con:
                con.execute("CREATE TABLE notes (x TEXT)")
        else:
            db.write_bytes(content)
        before = db.read_bytes()
        with pytest.raises(RegbenchError, match="results store .* (is empty|has no regbench tables)"):
            run(_opts(root, split, out, resume=True))
        assert db.read_bytes() == before
        _one_line_error(*_cli("report", str(out), "--no-plots"), "results store")


def test_report_never_writes_into_the_store_it_reads(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out, limit=2))
    with sqlite3.connect(out / "results.sqlite") as con:  # a store of an older regbench: fewer columns
        con.execute("ALTER TABLE pairs DROP COLUMN data_hash")
    for path in out.glob("results.sqlite*"):
        path.chmod(0o444)
    data_files = lambda: {p.name: p.read_bytes() for p in out.glob("results.sqlite*")  # noqa: E731
                          if not p.name.endswith("-shm")}  # -shm: the readers' shared index, not data
    before = data_files()
    code, text = _cli("report", str(out), "--no-plots")
    assert code == 0, text
    assert "identity" in text
    assert data_files() == before
    with sqlite3.connect(out / "results.sqlite") as con:
        assert "data_hash" not in {row[1] for row in con.execute("PRAGMA table_info(pairs)")}


def test_a_damaged_store_or_bad_metadata_is_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    run(_opts(root, split, out))
    good = (out / "results.sqlite").read_bytes()
    with sqlite3.connect(out / "results.sqlite") as con:
        con.execute("UPDATE run SET value = '{not json' WHERE key = 'method'")
    _one_line_error(*_cli("report", str(out), "--no-plots"), "not JSON")
    (out / "results.sqlite").write_bytes(good)
    db = out / "results.sqlite"
    data = bytearray(db.read_bytes())
    page = 4096
    assert len(data) > 2 * page
    data[page:2 * page] = b"\xa5" * page  # garbage over the second page (a table's b-tree)
    db.write_bytes(bytes(data))
    for path in out.glob("results.sqlite-*"):
        path.unlink()
    _one_line_error(*_cli("report", str(out), "--no-plots"), "results store")


# --- simulator temporaries --------------------------------------------------------------------------------------

WRITER = """
import sys, time
from pathlib import Path
from regbench.datasets.sim.temporaries import writing
with writing(Path(sys.argv[1])) as folder:
    (folder / "velodyne").mkdir()
    print("writing", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _writer(folder: Path, sleep_s: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder), str(sleep_s)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "writing"
    return proc


def test_abandoned_simulator_temporaries_are_removed_but_never_one_a_live_process_writes(tmp_path):
    from regbench.datasets.sim.temporaries import remove_abandoned

    seqs = tmp_path / "sequences"
    live = _writer(seqs / ".tmp-00-1-aaaaaaaa", 60)  # its name's PID (1) is alive too: the lock decides
    killed_folder = seqs / ".tmp-01-1-bbbbbbbb"
    killed = _writer(killed_folder, 60)
    killed.kill()  # kill -9 mid-generation: the folder stays, its lock file stays, unlocked
    killed.wait()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    unlocked = seqs / f".tmp-02-{dead.stdout.strip()}-cccccccc"  # no lock file (an older regbench): by PID
    (unlocked / "velodyne").mkdir(parents=True)
    publishing = seqs / f".tmp-03-{os.getpid()}-dddddddd"  # lock file already dropped, writer (us) alive
    publishing.mkdir()
    (seqs / "00").mkdir()  # a finished sequence is never touched
    try:
        removed = remove_abandoned(seqs)
        assert sorted(p.name for p in removed) == [killed_folder.name, unlocked.name]
        assert (seqs / ".tmp-00-1-aaaaaaaa" / "velodyne").is_dir() and publishing.is_dir() and (seqs / "00").is_dir()
    finally:
        live.kill()
        live.wait()
    assert [p.name for p in remove_abandoned(seqs)] == [".tmp-00-1-aaaaaaaa"]  # its writer is gone now


def test_the_next_generation_cleans_the_cache(tmp_path):
    from regbench.datasets.sim import SimDataset
    from regbench.datasets.sim.params import SimParams

    data = SimDataset(SimParams(frames=2, beams=16, azimuth_step_deg=1.0, sequences=2), data_root=tmp_path)
    seqs = data.root / "sequences"
    killed = _writer(seqs / ".tmp-01-1-eeeeeeee", 60)
    killed.kill()
    killed.wait()
    data.prepare()
    assert sorted(p.name for p in seqs.iterdir()) == ["00", "01"]


# --- bad input: one line ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("body, needles", [
    ('[dataset]\nname = "kitti"\nsequences = ["00"]\n[[perturbation]]\nname = "gaussian"\n',
     ["unknown top-level key 'perturbation'", "'perturb'"]),
    ('version = "x"\n[dataset]\nname = "kitti"\n', ["version must be"]),
    ('dataset = "sim"\n', ["dataset must be a table"]),
    ('perturb = 3\n[dataset]\nname = "kitti"\n', ["perturb must be an array of tables"]),
    ('[dataset]\nname = "kitti"\n[[perturb]]\nsigma = 0.3\n', ["[[perturb]] number 1 has no name"]),
    ('[dataset]\nname = "kitti"\nsequences = ["00"]\n[protocol]\nname = "consecutive"\nstrid = 2\n',
     ["'strid'", "'stride'"]),
    ('[dataset]\nname = "kitti"\nsequences = ["00"]\n[[perturb]]\nname = "gaussian"\nsgma = 2\n',
     ["'sgma'", "'sigma'"]),
    ('[datset]\nname = "kitti"\n', ["'datset'", "'dataset'"]),
])
def test_split_files_with_unknown_keys_or_wrong_types_are_one_line(tiny_kitti, tmp_path, body, needles):
    root, _, _ = tiny_kitti
    path = tmp_path / "bad.toml"
    path.write_text(body)
    _one_line_error(*_cli("run", "-m", "identity", "--split", str(path), "--data-root", str(root), "--out",
                          str(tmp_path / "run")), *needles)
    assert not (tmp_path / "run").exists()


def test_a_split_file_that_is_not_utf8_is_one_line(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('description = "pr\u00e9cis"\n[dataset]\nname = "sim"\n'.encode("latin-1"))
    _one_line_error(*_cli("run", "-m", "identity", "--split", str(path)), "not UTF-8")


def test_a_plugin_that_raises_in_init_is_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    _one_line_error(*_cli("run", "-m", "test-broken-init", "--plugin", HOSTILE, "--split", str(split),
                          "--data-root", str(root), "--out", str(tmp_path / "run")),
                    "test-broken-init", "ValueError: cannot find my weights")


@pytest.mark.parametrize("args, needle", [
    (["--timeout", "nan"], "--timeout"), (["--timeout", "inf"], "--timeout"), (["--timeout", "0"], "--timeout"),
    (["--seed", "4294967296"], "--seed"), (["--seed", "-1"], "--seed"),
    (["--max-memory", "nan"], "--max-memory"), (["--max-memory", "-2"], "--max-memory"),
    (["--retry-failed"], "--resume"),
])
def test_numbers_on_the_command_line_are_finite_and_in_range(tiny_kitti, tmp_path, args, needle):
    root, split, _ = tiny_kitti
    _one_line_error(*_cli("run", "-m", "identity", "--split", str(split), "--data-root", str(root), "--out",
                          str(tmp_path / "run"), *args), needle)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("command", [["train", "-m", "posdiffnet", "--split", "sim-train"],
                                     ["show", "--split", "sim", "--pair", "0", "--out", "x.png"]])
def test_other_commands_refuse_seeds_out_of_range(command):
    _one_line_error(*_cli(*command, "--seed", str(2**32)), "--seed", "32 bits")


def test_seeds_never_collide_and_32_bit_seeds_draw_as_before():
    import zlib

    draw = lambda seq: np.random.default_rng(seq).random(4)  # noqa: E731
    for seed in (0, 7, 2**32 - 1):  # exactly the streams of every run made before
        np.testing.assert_array_equal(draw(pair_seed(seed, PAIRS[0])),
                                      draw(np.random.SeedSequence([seed, zlib.crc32(PAIRS[0].encode())])))
    for seed in (2**32, -1, 2**40 + 3):  # these used to fold onto 0, 2**32 - 1 and 3
        with pytest.raises(RegbenchError, match="32 bits"):
            pair_seed(seed, PAIRS[0])


def test_no_more_workers_than_pairs(tiny_kitti, tmp_path, monkeypatch):
    import regbench.engine.pool as pool_module

    started = []

    class Counting(pool_module._Worker):
        def __init__(self, *args, **kwargs):
            started.append(1)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(pool_module, "_Worker", Counting)
    root, split, _ = tiny_kitti
    run(_opts(root, split, tmp_path / "run", workers=4, limit=2))
    assert len(started) == 2


def test_max_memory_fails_the_runaway_pair_only(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    result = run(_opts(root, split, tmp_path / "run", method="test-hog", plugins=[HOSTILE], max_memory_gb=1.0))
    df = read_run(result.run_dir)[1].set_index("pair_id")
    assert df.loc[PAIRS[2], "status"] == "failed" and "MemoryError" in df.loc[PAIRS[2], "error"]
    assert df.loc[PAIRS[2], "failure"] == "method"
    assert (df["status"].drop(PAIRS[2]) == "ok").all()
    assert read_run(result.run_dir)[0]["max_memory_gb"] == 1.0


# --- data check --deep ------------------------------------------------------------------------------------------

def test_data_check_deep_reads_every_scan(tmp_path):
    root = tmp_path / "kitti"
    write_kitti(root)
    scan = root / "sequences" / "00" / "velodyne" / "000003.bin"
    points = kitti.read_bin(scan)
    points[:100, :3] = np.nan
    kitti.write_bin(scan, points[:, :3], points[:, 3])
    code, text = _cli("data", "check", "kitti", "--data-root", str(root))
    assert code == 0 and "no problems found" in text and "--deep" in text, text  # names and sizes are fine
    code, text = _cli("data", "check", "kitti", "--data-root", str(root), "--deep")
    assert code == 1, text
    assert "00: 1 of 6 scan(s) cannot be used: 3 (scan 3 has 100 points with NaN" in text, text
    scan.unlink()
    scan.mkdir()  # a folder named like a scan
    code, text = _cli("data", "check", "kitti", "--data-root", str(root))
    assert code == 1 and "000003.bin" in text, text
