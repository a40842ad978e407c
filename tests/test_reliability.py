"""Defects a hostile probe found, one test per class: the process locale, report injection, files the harness
writes over, the identity of what ran, data at the door, perturbation bounds, numbers at the door, resources."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from regbench.errors import DataError

REPO = Path(__file__).resolve().parents[1]


def _program(*args: str, env: dict[str, str] | None = None, timeout: float = 300,
             file_size_limit: int | None = None) -> subprocess.CompletedProcess:
    """``regbench ARGS`` in a fresh interpreter, with ``env`` over this process's environment (and ``ulimit -f``
    in bytes where ``file_size_limit`` is given)."""
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))

    code = f"import sys; sys.argv = ['regbench', *{list(args)!r}]\nfrom regbench.cli import main\nmain()\n"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
                          preexec_fn=limit if file_size_limit is not None else None)


def _have_locale(name: str) -> bool:
    import locale

    saved = locale.setlocale(locale.LC_CTYPE)
    try:
        locale.setlocale(locale.LC_CTYPE, name)
        return True
    except locale.Error:
        return False
    finally:
        locale.setlocale(locale.LC_CTYPE, saved)


@pytest.mark.parametrize("lang", ["tr_TR.UTF-8", "C.UTF-8"])
def test_a_run_and_its_resume_store_every_pair_whatever_the_locale(tiny_kitti, tmp_path, lang):
    """Python's sqlite3 decided from the case-folded statement text whether a statement changes rows; under the
    Turkish dotless I an INSERT was not one, and every run stopped after its first pair."""
    from regbench.runs.store import read_run

    if not _have_locale(lang):
        from .conftest import missing

        missing("REGBENCH_REQUIRE_LOCALES", f"the locale {lang} is not installed (apt-get install locales; locale-gen)")
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    env = {"LANG": lang, "LC_ALL": lang}
    args = ("run", "--method", "identity", "--split", str(split), "--data-root", str(root), "--out", str(out))
    done = _program(*args, "--limit", "3", env=env)
    assert done.returncode == 0, done.stderr
    done = _program(*args, "--resume", env=env)
    assert done.returncode == 0, done.stderr
    meta, df = read_run(out)
    assert sorted(df["idx"]) == [0, 1, 2, 3, 4] and df["status"].eq("ok").all()
    grid = tmp_path / "grid.toml"
    grid.write_text(f'methods = ["identity"]\nsplits = ["{split}"]\nseeds = [0, 1]\nlimit = 3\n'
                    f'data_root = "{root}"\n')
    done = _program("sweep", str(grid), "--out", str(tmp_path / "sweep"), env=env)
    assert done.returncode == 0, done.stderr
    cells = sorted(p for p in (tmp_path / "sweep").iterdir() if p.is_dir())
    assert len(cells) == 2 and all(len(read_run(c)[1]) == 3 for c in cells)


def _cli(*args: str):
    from click.testing import CliRunner

    from regbench.cli import main

    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output


def _assert_one_line_error(code: int, out: str, *needles: str) -> None:
    assert code == 2 and "Traceback" not in out, out
    assert any(line.startswith("error:") for line in out.splitlines()), out
    for needle in needles:
        assert needle in out, out


@pytest.fixture
def tiny_run(tiny_kitti, tmp_path) -> tuple[Path, tuple[str, ...]]:
    """A finished identity run of the tiny KITTI split (3 pairs) and the arguments that made it."""
    root, split, _ = tiny_kitti
    args = ("--method", "identity", "--split", str(split), "--data-root", str(root), "--limit", "3")
    out = tmp_path / "run"
    code, text = _cli("run", *args, "--out", str(out))
    assert code == 0, text
    return out, args


def test_the_run_lock_never_writes_through_a_link(tiny_kitti, tmp_path):
    """The owner lock followed a symlink at RUN/.lock and truncated its target (and wrote its PID into it)."""
    root, split, _ = tiny_kitti
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    for kind in ("symlink", "hardlink"):
        out = tmp_path / f"run-{kind}"
        out.mkdir()
        (out / ".lock").symlink_to(victim) if kind == "symlink" else os.link(victim, out / ".lock")
        code, text = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                          "--limit", "2", "--out", str(out))
        _assert_one_line_error(code, text, ".lock")
        assert victim.read_text() == "precious\n"


def test_a_report_never_replaces_a_store_or_a_run_folders_files(tiny_run, tmp_path):
    run, _ = tiny_run
    store = run / "results.sqlite"
    before = store.read_bytes()
    link = tmp_path / "innocent.md"
    link.symlink_to(store)
    for out in (store, run / "pairs.csv", run / "summary.json", link, run / ".." / run.name / "results.sqlite"):
        code, text = _cli("report", str(run), "--out", str(out), "--no-plots")
        _assert_one_line_error(code, text, "--out")
    assert store.read_bytes() == before and link.is_symlink()
    code, text = _cli("report", str(run), "--out", str(tmp_path / "fine.md"), "--no-plots")
    assert code == 0 and (tmp_path / "fine.md").read_text().startswith("#"), text


def test_a_run_inside_a_sweep_folder_must_be_one_of_its_cells(tiny_run, tmp_path):
    from regbench.runs.discovery import write_order

    run, args = tiny_run
    sweep = tmp_path / "sweep"
    write_order(sweep, [sweep / "cell-a"], "grid.toml")
    for out in (sweep / "stranger", sweep):
        code, text = _cli("run", *args, "--out", str(out))
        _assert_one_line_error(code, text, "sweep")
        assert not (out / "results.sqlite").exists()
    code, text = _cli("run", *args, "--out", str(sweep / "cell-a"))  # the sweep's own cell: allowed
    assert code == 0, text


def test_other_weights_behind_the_same_checkpoint_path_are_another_run(tiny_kitti, tmp_path):
    """Only the checkpoint's path was in the run identity: new weights behind it, resumed, mixed two models."""
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    weights = tmp_path / "model.txt"
    weights.write_text("0.5")
    plugin = str(REPO / "tests" / "plugins" / "weighted.py")
    args = ("run", "--plugin", plugin, "--method", "test-weighted", "-o", f"checkpoint={weights}", "--split",
            str(split), "--data-root", str(root), "--out", str(tmp_path / "run"))
    code, text = _cli(*args, "--limit", "2")
    assert code == 0, text
    weights.write_text("0.7")
    code, text = _cli(*args, "--resume")
    _assert_one_line_error(code, text, "weights")
    assert len(read_run(tmp_path / "run")[1]) == 2
    weights.write_text("0.5")  # the same content again: the same run, resumed
    code, text = _cli(*args, "--resume")
    assert code == 0, text
    assert read_run(tmp_path / "run")[1]["est_3"].eq(0.5).all()


@pytest.mark.parametrize("perturb, needle", [
    ("gaussian:sigma=0.1,sigma=0.2", "given twice"),
    ("gaussian:sigma=1e39", "sigma"),
    ("gaussian:sigma=nan", "finite"),
    ("se3:x_m=inf", "finite"),
    ("se3:yaw_deg=1e30", "yaw_deg"),
    ("dropout:fraction=nan", "finite"),
    ("outliers:count=99999999999999999999999", "count"),
])
def test_a_perturbation_parameter_out_of_bounds_or_repeated_is_refused(tiny_kitti, perturb, needle):
    root, split, _ = tiny_kitti
    code, text = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                      "--perturb", perturb, "--limit", "1")
    _assert_one_line_error(code, text, needle)


def test_a_pair_the_perturbations_leave_empty_is_a_data_failure_never_ok(tiny_kitti, tmp_path):
    """`crop:max_range_m=0.001` handed methods empty clouds, and ICP scored them "ok"."""
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    code, text = _cli("run", "--method", "icp", "--split", str(split), "--data-root", str(root),
                      "--perturb", "crop:max_range_m=0.001", "--limit", "2", "--out", str(out))
    assert code == 0, text
    df = read_run(out)[1]
    assert df["status"].eq("failed").all() and df["failure"].eq("data").all(), df[["status", "failure", "error"]]
    assert df["error"].str.contains("perturbed source cloud is empty").all()
    assert df["error"].str.contains("crop").all()


@pytest.mark.parametrize("command, args, needle", [
    ("run", ["--timeout", "2200000"], "--timeout"),
    ("run", ["--max-memory", "1e300"], "--max-memory"),
    ("run", ["--max-memory", "1e-12"], "--max-memory"),
    ("run", ["-o", "voxel_size=1e400"], "finite"),
    ("run", ["-o", "max_iterations=99999999999999999999999"], "max_iterations"),
    ("show", ["--extent", "1e308"], "--extent"),
    ("analyze", ["--seed", "-1"], "--seed"),
    ("train", ["--lr", "inf"], "--lr"),
    ("train", ["--weight-decay", "nan"], "--weight-decay"),
    ("train", ["--lr-gamma", "nan"], "--lr-gamma"),
])
def test_every_number_at_the_door_is_range_checked_in_one_line(tiny_kitti, tmp_path, command, args, needle):
    root, split, _ = tiny_kitti
    common = ["--split", str(split), "--data-root", str(root)]
    argv = {"run": ["run", "--method", "icp", *common, "--limit", "1", "--out", str(tmp_path / "r")],
            "show": ["show", *common, "--pair", "0", "--out", str(tmp_path / "v.png")],
            "analyze": ["analyze", "features", *common, "--out", str(tmp_path / "a")],
            "train": ["train", "--method", "posdiffnet", *common, "--out", str(tmp_path / "t"), "--epochs", "1"]}
    code, text = _cli(*argv[command], *args)
    _assert_one_line_error(code, text, needle)


@pytest.mark.parametrize("timeout", ["nan", "inf", "3e6"])
def test_a_sweep_files_timeout_is_range_checked(tmp_path, timeout):
    sweep = tmp_path / "grid.toml"
    sweep.write_text(f'methods = ["identity"]\nsplits = ["sim"]\ntimeout = {timeout}\n')
    code, text = _cli("sweep", str(sweep), "--dry-run")
    _assert_one_line_error(code, text, "timeout")


def test_model_facts_that_are_not_numbers_are_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    plugin = tmp_path / "chatty.py"
    plugin.write_text("from regbench.methods.base import Identity\n\n"
                      "class Chatty(Identity):\n    name = 'test-chatty'\n\n"
                      "    def model_facts(self):\n        return 'a big model'\n")
    code, text = _cli("run", "--plugin", str(plugin), "--method", "test-chatty", "--split", str(split),
                      "--data-root", str(root), "--limit", "1", "--out", str(tmp_path / "r"))
    _assert_one_line_error(code, text, "model_facts()")


def test_every_string_reaching_a_report_is_escaped_for_its_format(tiny_kitti, tmp_path):
    """A newline in a run folder's name ended a LaTeX comment (pdflatex then ran ``\\input``), a label starting
    with ``=`` was a formula in the CSV report, and HTML tags in a label landed raw in the Markdown report."""
    import io

    import pandas as pd

    root, split, _ = tiny_kitti
    evil = tmp_path / "evil\n\\input{passwd.txt}"
    formula = tmp_path / "formula"
    for out, label in ((evil, "<img src=x onerror=alert(1)>"), (formula, "=HYPERLINK(\"http://x\")")):
        code, text = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                          "--limit", "1", "--out", str(out), "--label", label)
        assert code == 0, text
    reports = {}
    for fmt in ("latex", "csv", "md"):
        code, text = _cli("report", str(evil), str(formula), "--format", fmt, "--no-plots",
                          "--out", str(tmp_path / f"report.{fmt}"))
        assert code == 0, text
        reports[fmt] = (tmp_path / f"report.{fmt}").read_text()
    assert not any(line.lstrip().startswith("\\input") for line in reports["latex"].splitlines())
    assert "\\x0a" in reports["latex"] or "textbackslash{}x0a" in reports["latex"]
    cells = pd.read_csv(io.StringIO(reports["csv"]), dtype=str).fillna("").to_numpy().ravel()
    assert not any(str(c).startswith(("=", "+", "@")) for c in cells)
    assert "'=HYPERLINK" in reports["csv"]
    assert "<img" not in reports["md"] and "&lt;img src=x onerror=alert(1)&gt;" in reports["md"]
    assert not any(line.startswith("\\input") for line in reports["md"].splitlines())


def _edit_line(path: Path, number: int, edit) -> None:
    lines = path.read_text().splitlines()
    lines[number - 1] = edit(lines[number - 1])
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("damage, needle", [
    ("calib-nan", "calib.txt:1: the velodyne-to-camera calibration Tr has NaN"),
    ("calib-zero", "calib.txt:1: the velodyne-to-camera calibration Tr is not rigid"),
    ("pose-scaled", "00.txt:3: the pose is not rigid"),
    ("poses-short", "has 4 poses, but"),
])
def test_kitti_data_that_is_not_data_is_refused_at_load_naming_the_file_and_line(tiny_kitti, damage, needle):
    from regbench.datasets import kitti

    root, split, _ = tiny_kitti
    calib, poses = root / "sequences" / "00" / "calib.txt", root / "poses" / "00.txt"
    if damage == "calib-nan":
        _edit_line(calib, 1, lambda line: line.replace(line.split()[1], "nan", 1))
    elif damage == "calib-zero":
        calib.write_text("Tr: " + " ".join(["0"] * 12) + "\n")
    elif damage == "pose-scaled":  # a rotation scaled by 1.01: not rigid
        _edit_line(poses, 3, lambda line: " ".join(f"{float(v) * (1.01 if k % 4 != 3 else 1):.9e}"
                                                   for k, v in enumerate(line.split())))
    else:
        poses.write_text("\n".join(poses.read_text().splitlines()[:4]) + "\n")
    code, text = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root), "--limit", "1",
                      "--out", str(root.parent / "run"))
    _assert_one_line_error(code, text, needle)
    code, text = _cli("data", "check", "kitti", "--data-root", str(root), "--deep")
    reported = "beyond the last pose" if damage == "poses-short" else needle.split(": ", 1)[1]
    assert code != 0 and "Traceback" not in text and reported in text, text
    if damage != "poses-short":
        with pytest.raises(DataError, match=needle.split(":")[0]):
            kitti.read_calib_tr(calib), kitti.read_poses(poses)


@pytest.mark.parametrize("header", ["-1 2 5", "0 7 5", "3 3 5", "0 1"])
def test_a_3dmatch_gt_log_with_impossible_indices_is_a_data_error_naming_the_line(tmp_path, header):
    from regbench.datasets.threedmatch import read_gt_log, write_gt

    path = tmp_path / "gt.log"
    write_gt(path, [(0, 1, 5, np.eye(4)), (1, 2, 5, np.eye(4))])
    _edit_line(path, 6, lambda line: header)
    with pytest.raises(DataError, match=r"gt.log:6: .*(indices|header)"):
        read_gt_log(path)


def test_a_truncated_ply_is_a_data_error_naming_the_file(tmp_path):
    """Open3D reads a truncated PLY without an error (the missing points are garbage); a run then counted it as a
    method failure."""
    import open3d as o3d

    from regbench.datasets.generic import read_point_file

    rng = np.random.default_rng(0)
    path = tmp_path / "cloud_bin_0.ply"
    o3d.t.io.write_point_cloud(str(path), o3d.t.geometry.PointCloud(rng.random((500, 3), dtype=np.float32)))
    whole = read_point_file(path)
    assert len(whole) == 500
    path.write_bytes(path.read_bytes()[:-700])
    with pytest.raises(DataError, match="cloud_bin_0.ply: truncated"):
        read_point_file(path)
    text = tmp_path / "short.ply"
    text.write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
                    "end_header\n1 2 3\n4 5 6\n")
    with pytest.raises(DataError, match="short.ply: 2 data lines, its header declares 5"):
        read_point_file(text)


def test_resources_are_one_line_naming_the_path_and_the_run_stays_resumable(tiny_kitti, tmp_path):
    """A file-size limit (ulimit -f; a full disk reads the same) killed the run with SIGXFSZ or a traceback, and a
    home the simulator cache cannot be made in was a traceback."""
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    args = ("run", "--method", "identity", "--split", str(split), "--data-root", str(root), "--out", str(out))
    done = _program(*args, file_size_limit=20_000)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "error: file too large writing" in done.stderr or "results store cannot" in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()[-1]) < 400
    done = _program(*args, "--resume")
    assert done.returncode == 0, done.stderr
    assert sorted(read_run(out)[1]["idx"]) == [0, 1, 2, 3, 4]

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    env = {"HOME": str(blocker / "home"), "REGBENCH_CACHE": ""}
    done = _program("run", "--method", "identity", "--split", "sim", "--limit", "1", "--out", str(tmp_path / "s"),
                    env=env)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "REGBENCH_CACHE=" in done.stderr and str(blocker / "home") in done.stderr


def test_a_huge_grid_is_counted_first_and_its_dry_run_streams(tmp_path, monkeypatch):
    """A 1 M-cell sweep's --dry-run took 1.1 GB and 90 s before printing anything."""
    import time

    from regbench.cli import sweep_ui
    from regbench.engine import runner
    from regbench.sweep import driver
    from regbench.sweep.grid import read_sweep

    huge = tmp_path / "huge.toml"
    huge.write_text('methods = ["identity", "icp"]\nsplits = ["sim"]\nseeds = [' + ", ".join(map(str, range(1000)))
                    + ']\n[perturb.gaussian]\nsigma = [' + ", ".join(f"{k / 1000:.3f}" for k in range(500)) + "]\n")
    start = time.perf_counter()
    code, text = _cli("sweep", str(huge), "--dry-run")
    _assert_one_line_error(code, text, "1,000,000 cells", "--yes")
    assert time.perf_counter() - start < 5

    small = tmp_path / "small.toml"
    small.write_text('methods = ["identity"]\nsplits = [{ name = "sim", set = { frames = 4 } }]\nseeds = [0, 1, 2]\n')
    sweep = read_sweep(small)
    planned = []
    plan_run = runner.plan_run
    monkeypatch.setattr(driver, "plan_run", lambda *a, **k: planned.append(1) or plan_run(*a, **k))
    first = next(driver.iter_dry_run(sweep))  # the first cell's line is ready once it alone is planned
    assert len(planned) == 1 and first.stored == 0
    monkeypatch.setattr(sweep_ui, "TABLE_CELLS", 1)
    code, text = _cli("sweep", str(small), "--dry-run")
    assert code == 0, text
    lines = [line for line in text.splitlines() if line[:2] in ("1.", "2.", "3.")]
    assert len(lines) == 3 and all("new" in line for line in lines), text


#: what docs/design.md ("Determinism") promises: every method repeats its results bit for bit at --threads 1;
#: at --threads > 1 these were seen to differ between two identical runs (parallel reductions in Open3D's and
#: small_gicp's thread pools sum in another order), and no method is promised to repeat.
DIFFER_WITH_THREADS = ("gicp", "vgicp", "small-gicp", "kiss-icp", "fpfh-ransac")
#: genz-icp's native library keeps state across its fresh pipelines: a pair's result depends on the pairs its
#: worker registered before (so on --workers and --resume), at any thread count. Documented as not repeatable.
HISTORY_DEPENDENT = ("genz-icp",)
CLASSICAL = ("icp", "icp-p2l", "gicp", "vgicp", "small-gicp", "kiss-icp", "kiss-matcher", "fpfh-ransac", "fpfh-mac",
             "fpfh-sc2pcr")
#: fewer correspondences for the global methods, so that the test stays short (their code paths are the same)
SMALL = {"fpfh-mac": {"max_keypoints": "600", "max_correspondences": "400"},
         "fpfh-sc2pcr": {"max_keypoints": "600", "max_points": "600"}, "fpfh-ransac": {"max_keypoints": "600"}}


def test_every_classical_method_repeats_its_results_bit_for_bit_at_one_thread(tiny_kitti):
    """Two workers of --threads 1 give the same transforms, whatever the worker computed before (here: the other
    evaluator's pairs). In a fresh process pinned to one CPU before any library starts its thread pool, as the
    pool's workers are (a pool sized earlier, in this test process, would not be one thread)."""
    from regbench.registry import methods

    root, split, _ = tiny_kitti
    assert set(DIFFER_WITH_THREADS) <= set(CLASSICAL) and set(CLASSICAL + HISTORY_DEPENDENT) <= set(methods.names())
    code = f"""
import os, sys
os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})
import numpy as np
from regbench.engine.worker import PairEvaluator, limit_threads
from regbench.recipe import Recipe
limit_threads(1)
differ = []
for name in {CLASSICAL!r}:
    runs = []
    for _ in range(2):
        evaluator = PairEvaluator(Recipe(name, {SMALL!r}.get(name, {{}}), {str(split)!r}, {{}}, 0, (), (),
                                         {str(root)!r}), threads=1)
        runs.append([evaluator.evaluate(spec) for spec in evaluator.split.pairs(limit=2)])
    for a, b in zip(*runs):
        if not (a.status == b.status == "ok" and np.array_equal(a.T_est, b.T_est)):
            differ.append((name, a.status, b.status, a.error))
print("DIFFER", differ)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert "DIFFER []" in done.stdout, done.stdout + done.stderr[-3000:]
