"""The command line: clean one-line errors for bad input, plugins, listings, a fast --help."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.datasets import kitti

from .conftest import write_split

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _run(*args: str):
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def _assert_clean_error(code: int, out: str, *needles: str) -> None:
    assert code == 2, out
    assert "Traceback" not in out
    error_lines = [line for line in out.splitlines() if line.startswith("error:")]
    assert error_lines, out
    for needle in needles:
        assert needle in out, out


def test_help_does_not_import_heavy_libraries():
    code = ("import sys; from regbench.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('open3d', 'torch', 'pandas', 'matplotlib', 'scipy', 'rich') if m in sys.modules]\n"
            "print('HEAVY', heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert "HEAVY []" in out, out
    assert "run" in out and "report" in out and "list" in out


def _as_the_program(*args: str) -> subprocess.CompletedProcess:
    """``regbench ARGS`` as the installed script runs it (its argv[0] is ``regbench``), in a fresh interpreter that
    says at exit (from an atexit handler) which heavy libraries its main process imported."""
    code = ("import atexit, sys\n"
            "atexit.register(lambda: print('HEAVY', [m for m in ('open3d', 'torch', 'scipy') if m in sys.modules]))\n"
            f"sys.argv = ['regbench', *{list(args)!r}]\n"
            "from regbench.cli import main\nmain()\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_a_run_as_the_program_ends_complete_and_its_main_process_imports_no_open3d(tiny_kitti, tmp_path):
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    outs = {}
    for how in ("program", "cli runner"):
        out = tmp_path / how
        args = ("run", "--method", "icp-p2l", "--split", str(split), "--data-root", str(root), "--out", str(out),
                "--workers", "2")
        if how == "program":  # the fork server started before click; the exit skips the interpreter's teardown
            done = _as_the_program(*args)
            assert done.returncode == 0, done.stderr
            assert "HEAVY []" in done.stdout  # Open3D is the workers' (and the server's), and atexit handlers ran
            assert "pairs evaluated" in done.stderr and str(out) in done.stderr  # the summary was flushed
        else:
            code, text = _run(*args)
            assert code == 0, text
        assert (out / "summary.json").is_file()
        outs[how] = read_run(out)[1].drop(columns=["time_s", "mem_mb", "prep_s", "finished_at"])
    assert len(outs["program"]) == 5 and outs["program"]["status"].eq("ok").all()
    pd.testing.assert_frame_equal(outs["program"].sort_values("pair_id", ignore_index=True),
                                  outs["cli runner"].sort_values("pair_id", ignore_index=True), check_exact=True)


def test_the_installed_regbench_script_runs_with_forked_workers(tiny_kitti, tmp_path):
    """The console script itself (what the README's commands run): a worker that multiprocessing starts runs the
    script again to rebuild its ``__main__``, with the program's argv; it must not take itself for the program
    (it once tried to start a fork server of its own there, and every worker failed to start)."""
    from regbench.runs.store import read_run

    script = Path(sys.executable).with_name("regbench")
    assert script.is_file(), f"{script}: regbench is not installed in this environment (pip install -e .)"
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    done = subprocess.run([str(script), "run", "--method", "icp-p2l", "--split", str(split), "--data-root", str(root),
                           "--out", str(out), "--workers", "2"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert "spawn" not in done.stderr  # no fallback: the workers were forked from the server
    df = read_run(out)[1]
    assert len(df) == 5 and df["status"].eq("ok").all()


def test_a_failed_run_as_the_program_exits_with_its_code_and_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    done = _as_the_program("run", "--method", "icp-p2", "--split", str(split), "--data-root", str(root))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "error: unknown method 'icp-p2'" in done.stderr and "HEAVY []" in done.stdout, done.stderr


def test_unknown_method_suggests_close_names(tiny_kitti):
    root, split, _ = tiny_kitti
    code, out = _run("run", "--method", "icp-p2p", "--split", str(split), "--data-root", str(root))
    _assert_clean_error(code, out, "unknown method 'icp-p2p'", "'icp-p2l'")


def test_unknown_split_suggests_close_names():
    code, out = _run("run", "--method", "icp", "--split", "sim-nosie")
    _assert_clean_error(code, out, "unknown split 'sim-nosie'", "'sim-noise'")


def test_unknown_command_suggests():
    result = CliRunner().invoke(main, ["rnu"])
    assert result.exit_code == 2 and "Did you mean 'run'" in result.output


@pytest.mark.parametrize("args, needles", [
    (["-o", "max_iterations=lots"], ["bad value 'lots'", "max_iterations"]),
    (["-o", "voxel_sise=0.3"], ["unknown icp option 'voxel_sise'", "voxel_size"]),
    (["-o", "voxel_size"], ["-o expects key=value"]),
    (["-s", "sequencs=00"], ["unknown split parameter 'sequencs'", "'sequences'"]),
    (["-s", "stride=0"], ["stride and every must be >= 1"]),
    (["--perturb", "gaussian:sigma=-1"], ["sigma must be in [0, 1000]"]),
    (["--perturb", "gausian"], ["unknown perturbation 'gausian'", "'gaussian'"]),
    (["--limit", "0"], ["--limit must be >= 1"]),
])
def test_bad_overrides_are_one_line_errors(tiny_kitti, args, needles):
    root, split, _ = tiny_kitti
    code, out = _run("run", "--method", "icp", "--split", str(split), "--data-root", str(root), *args)
    _assert_clean_error(code, out, *needles)


def test_missing_data_folder_shows_expected_layout(tmp_path):
    split = write_split(tmp_path / "k.toml")
    code, out = _run("run", "--method", "identity", "--split", str(split), "--data-root", str(tmp_path / "nowhere"))
    _assert_clean_error(code, out, "has no 'sequences' folder", "sequences/XX/velodyne/NNNNNN.bin", "poses/XX.txt")


def test_corrupt_scan_is_a_clear_error(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    scan = root / "sequences" / "00" / "velodyne" / "000001.bin"
    scan.write_bytes(scan.read_bytes()[:-6])
    code, out = _run("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                     "--out", str(tmp_path / "run"))
    _assert_clean_error(code, out, "corrupt scan", "000001.bin", "not a multiple of 16")


@pytest.mark.parametrize("content, needle", [("nan", "NaN or infinite"), ("empty", "is empty")])
def test_nan_points_and_empty_clouds_are_clear_errors(tiny_kitti, tmp_path, content, needle):
    root, split, _ = tiny_kitti
    scan = root / "sequences" / "00" / "velodyne" / "000002.bin"
    points = np.zeros((0, 3)) if content == "empty" else np.array([[1.0, 2.0, np.nan], [0, 0, 0]])
    kitti.write_bin(scan, points, np.zeros(len(points)))
    code, out = _run("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                     "--out", str(tmp_path / "run"))
    _assert_clean_error(code, out, needle, "scan 00/000002")


def test_example_plugin_runs_through_the_cli(tiny_kitti, tmp_path):
    root, split, poses = tiny_kitti
    code, out = _run("list", "methods", "--plugin", EXAMPLE)
    assert code == 0 and "centroid" in out
    code, out = _run("list", "methods", "centroid", "--plugin", EXAMPLE)
    assert code == 0 and "max_range_m" in out and "60.0" in out
    out_dir = tmp_path / "run"
    code, out = _run("run", "--plugin", EXAMPLE, "--method", "centroid", "--split", str(split), "--data-root",
                     str(root), "--out", str(out_dir), "-o", "max_range_m=100")
    assert code == 0, out
    assert "run folder" in out and str(out_dir) in out.replace("\n", "")
    from regbench.runs.store import read_run

    meta, df = read_run(out_dir)
    assert meta["method_config"] == {"max_range_m": 100.0}
    assert (df["status"] == "ok").all()


def test_listings_name_the_builtins():
    code, out = _run("list", "methods")
    assert code == 0
    for name in ("icp", "icp-p2l", "gicp", "small-gicp", "vgicp", "kiss-icp", "fpfh-ransac", "kiss-matcher",
                 "fpfh-sc2pcr", "fpfh-mac", "genz-icp"):
        assert name in out
    code, out = _run("list", "splits")
    assert code == 0 and all(s in out for s in ("sim", "sim-noise", "sim-synthetic", "sim-10m"))
    code, out = _run("list", "perturbations")
    assert code == 0 and "gaussian" in out and "se3" in out
    code, out = _run("list", "perturbations", "gaussian")
    assert code == 0 and "sigma" in out and "0.25" in out


def test_report_on_a_folder_that_is_not_a_run(tmp_path):
    code, out = _run("report", str(tmp_path))
    _assert_clean_error(code, out, "is not a regbench run folder")


def test_report_on_a_run_that_stopped_before_it_began(tmp_path):
    from regbench.runs.store import Store

    Store(tmp_path / "early").close()  # what a run stopped before it listed its pairs leaves behind
    code, out = _run("report", str(tmp_path / "early"), "--no-plots")
    _assert_clean_error(code, out, "holds no run yet")


def test_outputs_that_cannot_be_written_are_one_line_errors(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    blocker = tmp_path / "file"
    blocker.write_text("")  # a folder cannot be made under a file, whoever runs the tests
    common = ["--split", str(split), "--data-root", str(root)]
    code, out = _run("run", "--method", "identity", *common, "--out", str(blocker / "run"))
    _assert_clean_error(code, out, "cannot use", "as a run folder")
    code, out = _run("show", *common, "--pair", "0", "--out", str(blocker / "x.png"))
    _assert_clean_error(code, out, "cannot write", "x.png")
    code, out = _run("show", *common, "--pair", "0", "--out", str(tmp_path / "x.png"), "--save-clouds",
                     str(blocker / "clouds"))
    _assert_clean_error(code, out, "cannot write into")
    code, out = _run("data", "pairs", *common, "--out", str(blocker / "x.pairs"))
    _assert_clean_error(code, out, "cannot write", "x.pairs")


def test_an_option_of_a_method_without_options():
    code, out = _run("run", "--method", "identity", "--split", "sim", "-o", "voxel_size=1")
    _assert_clean_error(code, out, "unknown identity option 'voxel_size'", "There are none.")


SMALL_SIM = ["-s", "frames=8", "-s", "beams=16", "-s", "azimuth_step_deg=0.6"]


def test_sim_end_to_end_run_and_report(tmp_path):
    """The product's main path: run two methods on a simulated split, then report tables and plots."""
    runs = []
    for method in ("icp-p2l", "identity"):
        out = tmp_path / method
        code, text = _run("run", "--method", method, "--split", "sim-noise", "--limit", "4", "--out", str(out),
                          "--threads", "1", *SMALL_SIM)
        assert code == 0, text
        runs.append(str(out))
    report_path = tmp_path / "report.md"
    code, text = _run("report", *runs, "--out", str(report_path))
    assert code == 0, text
    report = report_path.read_text()
    assert "| icp-p2l |" in report and "| identity |" in report and "simulator" in report
    # icp-p2l must beat doing nothing: it is the bold (best) row of the RTE MAE column
    accuracy = report.split("## Accuracy, paper convention")[1].split("##")[0]
    icp_row = next(line for line in accuracy.splitlines() if line.startswith("| icp-p2l"))
    assert icp_row.split("|")[2].strip().startswith("**"), accuracy
    # the -s overrides name the column group, so its plot files too
    assert "sim-noise [frames=8 beams=16 azimuth_step_deg=0.6]" in report
    plots = sorted(p.name for p in (tmp_path / "report-plots").iterdir())
    stem = "ecdf_sim-noise_frames_8_beams_16_azimuth_step_deg_0.6_"
    assert plots == [f"{stem}_{m}.{ext}" for m in ("rre", "rte") for ext in ("png", "svg")]
    code, text = _run("report", *runs, "--format", "latex", "--no-plots")
    assert code == 0 and "\\begin{tabular}" in text and "\\textbf" in text


def test_sim_splits_follow_their_recipes():
    from regbench.split import Split

    overrides = {"frames": "40", "beams": "8", "azimuth_step_deg": "1.0"}
    far = Split("sim-10m", overrides).pairs()
    assert far, "no 10 m pairs"
    assert all(np.linalg.norm(p.T_gt[:3, 3]) > 7.0 for p in far)  # 10 m minus one stepped-back frame
    near = Split("sim", overrides).pairs()
    assert len(near) == 39 and all(np.linalg.norm(p.T_gt[:3, 3]) < 2.0 for p in near)
    synthetic = Split("sim-synthetic", overrides)
    pair = synthetic.load_pair(near[0], np.random.default_rng(0))
    assert pair.gt_provenance == "synthetic"
    assert not np.allclose(pair.T_gt, near[0].T_gt)
    noisy = Split("sim-noise", overrides)
    clean = Split("sim", overrides)
    a = noisy.load_pair(near[0], np.random.default_rng(0)).source.points
    b = clean.load_pair(near[0], np.random.default_rng(0)).source.points
    assert np.std(a - b) == pytest.approx(0.25, rel=0.05)


def test_report_to_an_unwritable_path_is_one_line(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    assert _run("run", "--method", "identity", "--split", str(split), "--data-root", str(root), "--out", str(out))[0] == 0
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, text = _run("report", str(out), "--out", str(blocker / "report.md"), "--no-plots")
    _assert_clean_error(code, text, "cannot write the report")


def test_checkpoint_flag_loads_the_given_weights(tiny_kitti, tmp_path):
    import json

    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    weights = Path(__file__).resolve().parents[1] / "regbench" / "methods" / "posdiffnet" / "weights"
    shipped = weights / "posdiffnet-nodiff-mini.pt"
    out = tmp_path / "run"
    code, text = _run("run", "--method", "posdiffnet-nodiff", "--split", str(split), "--data-root", str(root),
                      "--checkpoint", str(shipped), "--limit", "1", "--out", str(out))
    assert code == 0, text
    meta, df = read_run(out)
    assert meta["method_config"]["checkpoint"] == str(shipped)
    assert "posdiffnet-nodiff-mini.pt" in json.loads(df["info"].iloc[0])["weights"]
    code, text = _run("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                      "--checkpoint", str(shipped))
    _assert_clean_error(code, text, "unknown identity option 'checkpoint'")


METRIC_EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "rpe_metric.py")


def test_example_metric_plugin_reaches_pairs_csv_summary_and_report(tiny_kitti, tmp_path):
    """The README's metric plugin through the CLI: its column in pairs.csv, its summary in summary.json and its
    table in the report, each equal to the relative error computed here from the stored transforms."""
    import csv
    import json

    from regbench.runs.store import matrices, read_run

    root, split, _ = tiny_kitti
    out_dir = tmp_path / "run"
    code, out = _run("run", "--plugin", EXAMPLE, "--plugin", METRIC_EXAMPLE, "--method", "centroid", "--split",
                     str(split), "--data-root", str(root), "--out", str(out_dir))
    assert code == 0, out
    _, df = read_run(out_dir)
    est, gt = matrices(df, "est"), matrices(df, "gt")
    expected = 100 * np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1) / np.linalg.norm(gt[:, :3, 3], axis=1)
    assert np.all(np.isfinite(expected)) and np.ptp(expected) > 0  # the centroid baseline is not exact
    with open(out_dir / "pairs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    np.testing.assert_allclose([float(r["rpe_pct"]) for r in rows], expected, rtol=1e-9)
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["metrics"]["rpe"]["mean_pct"] == pytest.approx(expected.mean(), rel=1e-9)
    assert summary["metrics"]["rpe"]["pairs"] == len(expected)
    code, report = _run("report", str(out_dir), "--plugin", METRIC_EXAMPLE, "--no-plots")
    assert code == 0, report
    section = report.split("## Relative translation error")[1].split("##")[0]
    assert f"{expected.mean():.2f}" in section
    code, listed = _run("list", "metrics", "--plugin", METRIC_EXAMPLE)
    assert code == 0 and "rpe" in listed
    code, listed = _run("list", "metrics", "rpe", "--plugin", METRIC_EXAMPLE)
    assert code == 0 and "rpe_pct" in listed
