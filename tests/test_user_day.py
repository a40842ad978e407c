"""What a user sees: untrained learned methods said so, run messages, listings, data check, sweeps' --only."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from regbench.cli import main

DCP_TINY = ["-o", "emb_dims=32", "-o", "ff_dims=32", "-o", "k=8", "-o", "num_points=256", "-o", "heads=4"]


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def test_an_untrained_learned_method_says_so_on_the_console_and_in_the_report(tiny_kitti, tmp_path):
    pytest.importorskip("torch")
    root, split, _ = tiny_kitti
    out = tmp_path / "dcp"
    code, text = _run("run", "-m", "dcp", *DCP_TINY, "--split", split, "--data-root", root, "--limit", "2",
                      "--out", out)
    assert code == 0, text
    assert "warning: dcp runs with random (untrained) weights" in text
    assert "another configuration" in text  # the reason: the shipped weights are for the default widths
    assert "2 of 2 pairs ran with random (untrained) weights" in text
    code, report = _run("report", out, "--no-plots")
    assert code == 0, report
    assert "dcp (untrained)" in report
    # asked for explicitly (checkpoint=random), or with the shipped weights: no warning before a run
    from regbench.recipe import Recipe

    options = [tuple(o.split("=")) for o in DCP_TINY[1::2]]
    tiny = Recipe("dcp", options).build_method()
    assert tiny.untrained_reason() and "another configuration" in tiny.untrained_reason()
    asked = Recipe("dcp", [*options, ("checkpoint", "random")]).build_method()
    assert asked.untrained_reason() is None and Recipe("dcp").build_method().untrained_reason() is None


def test_list_prints_one_line_per_name_and_a_names_options():
    import dataclasses

    from regbench.methods.open3d_icp import SurfaceIcpConfig
    from regbench.registry import methods

    code, out = _run("list", "methods")
    assert code == 0, out
    lines = out.strip().splitlines()
    names = methods.names()
    assert len(lines) == len(names) + 1  # one line each, and the hint
    assert [line.split()[0] for line in lines[:-1]] == names
    code, out = _run("list", "methods", "icp-p2l")
    assert code == 0, out
    for f in dataclasses.fields(SurfaceIcpConfig):
        row = next(line for line in out.splitlines() if f" {f.name} " in line)
        assert str(f.default) in row, row
    assert "neighbourhood radius (m) for normal estimation" in out
    code, info = _run("info", "icp-p2l")
    assert code == 0 and info == out
    code, out = _run("info", "gaussian")
    assert code == 0 and "(perturbation)" in out and "standard deviation per coordinate" in out
    code, out = _run("info", "sim-noise")
    assert code == 0 and "(split)" in out and "gaussian" in out
    code, out = _run("list", "metrics", "indoor")
    assert code == 0 and "indoor_err_m2" in out and "not by `regbench rescore`" in out
    code, out = _run("info", "icp-p2ll")
    assert code == 2 and "Traceback" not in out and "Did you mean 'icp-p2l'" in out


def test_a_partial_kitti_download_is_told_from_a_broken_one(tiny_kitti, tmp_path):
    import shutil

    from .conftest import write_split

    root, split, _ = tiny_kitti
    shutil.copy(root / "poses" / "00.txt", root / "poses" / "10.txt")  # sequence 10: its poses only
    code, out = _run("data", "check", "kitti", "--data-root", root)
    assert code == 0, out
    assert "only poses (normal for a partial download)" in out and "no problems found" in out
    needs_10 = write_split(tmp_path / "ten.toml", dataset='name = "kitti"\nsequences = ["10"]')
    code, out = _run("data", "check", "kitti", "--data-root", root, "--split", needs_10)
    assert code == 1 and "split ten needs sequences 10; 10 has no scans here" in out
    assert "-s sequences=00" in out
    code, out = _run("data", "check", "kitti", "--data-root", root, "--split", split)
    assert code == 0 and "split tiny: its sequences 00 are complete here" in out, out
    # the run's error names the split's sequences, the ones found and the -s that runs them
    code, out = _run("run", "-m", "identity", "--split", needs_10, "--data-root", root, "--out", tmp_path / "r")
    assert code == 2 and "Traceback" not in out
    assert "the split needs KITTI sequence 10" in out and "Found complete: 00 (6 scans)" in out
    assert "Run what is there with -s sequences=00" in out
    code, out = _run("run", "-m", "identity", "--split", needs_10, "-s", "sequences=00", "--data-root", root,
                     "--limit", "1", "--out", tmp_path / "r")
    assert code == 0, out
    # a sequence with scans but no calibration is broken, not partial
    (root / "sequences" / "10" / "velodyne").mkdir(parents=True)
    shutil.copy(root / "sequences" / "00" / "velodyne" / "000000.bin", root / "sequences" / "10" / "velodyne")
    code, out = _run("data", "check", "kitti", "--data-root", root)
    assert code == 1 and "10: calibration file not found" in out


def test_rerunning_a_complete_run_says_so_and_prints_its_report_command(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "run"
    args = ["run", "-m", "identity", "--split", split, "--data-root", root, "--limit", "3", "--out", out]
    code, text = _run(*args)
    assert code == 0 and "3 pairs evaluated" in text and f"report: regbench report {out}" in text, text
    for again in (args, [*args, "--resume"]):
        code, text = _run(*again)
        assert code == 0, text
        assert "the run is complete: all 3 pairs were stored already; nothing was run" in text
        assert f"report: regbench report {out}" in text
    code, text = _run(*args[:-4], "--limit", "4", "--out", out)  # more pairs asked for: not complete
    assert code == 2 and "already holds 3 of its 4 pairs: add --resume" in text
    code, text = _run("report", tmp_path / "nope")
    assert code == 2 and f"{tmp_path / 'nope'} does not exist" in text


def test_no_preparation_bar_when_the_scans_come_from_the_cache():
    from regbench.cli.ui import RichProgress

    progress = RichProgress("x")
    progress.preparing(100, 100)  # every scan cached: nothing to show
    progress.refining(5, 5)
    assert progress.prep_task is None and progress.refine_task is None and not progress.bar.tasks
    progress.preparing(40, 100)  # some to simulate: a bar, which then completes
    progress.preparing(100, 100)
    assert progress.bar.tasks[progress.prep_task].completed == 100


@pytest.mark.parametrize("words, cword, expected", [
    ("regbench run --method icp", 3, {"icp", "icp-p2l"}),
    ("regbench run --split sim-noi", 3, {"sim-noise", "sim-noise-paper"}),
    ("regbench run --perturb gauss", 3, {"gaussian:"}),
    ("regbench list metrics i", 3, {"isotropic", "indoor"}),
    ("regbench info kiss", 2, {"kiss-icp", "kiss-matcher"}),
    ("regbench rescore runs --metric rec", 4, {"recall"}),
])
def test_shell_completion_completes_names(words, cword, expected):
    result = CliRunner().invoke(main, [], prog_name="regbench",
                                env={"_REGBENCH_COMPLETE": "bash_complete", "COMP_WORDS": words,
                                     "COMP_CWORD": str(cword)})
    assert result.exit_code == 0, result.output
    assert {line.split(",", 1)[1] for line in result.output.splitlines()} == expected


EXTRAS_ONLY = ("torch", "torchdiffeq", "ray", "playwright", "igraph", "genz_icp", "evo", "pytest")


def test_the_demo_needs_only_the_core(tmp_path):
    """What `make demo` installs (scripts/bootstrap.sh demo: no extra) is enough for the demo's two commands: they
    run, workers included, with every extra's package unimportable."""
    import os
    import subprocess
    import sys

    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(
        "import sys\n"
        "class Block:\n"
        f"    names = {EXTRAS_ONLY!r}\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in self.names:\n"
        "            raise ImportError(f'{name} is an extra, not installed by make demo')\n"
        "sys.meta_path.insert(0, Block())\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(blocker), *sys.path])}
    program = "import sys; from regbench.cli import main; sys.argv[0] = 'regbench'; main()"
    run_dir, report = tmp_path / "demo", tmp_path / "demo.md"
    for args in (["run", "--method", "icp-p2l", "--split", "sim", "-s", "frames=4", "--limit", "3", "--workers", "2",
                  "--out", str(run_dir), "--resume"], ["report", str(run_dir), "--out", str(report)]):
        done = subprocess.run([sys.executable, "-c", program, *args], env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        assert "is an extra" not in done.stderr
    assert "icp-p2l" in report.read_text()
    check = subprocess.run([sys.executable, "-c", "import torch"], env=env, capture_output=True, text=True)
    assert check.returncode != 0 and "is an extra" in check.stderr  # the blocker works


def test_bootstrap_takes_a_profile():
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "bootstrap.sh"
    done = subprocess.run(["bash", str(script), "everything"], capture_output=True, text=True)
    assert done.returncode == 2 and "usage: scripts/bootstrap.sh [demo|test]" in done.stderr
    makefile = (script.parents[1] / "Makefile").read_text()
    assert "demo: setup-demo" in makefile and "scripts/bootstrap.sh demo" in makefile


def test_the_terminal_summary_prints_the_reports_numbers(tiny_kitti, tmp_path):
    from pathlib import Path

    root, split, _ = tiny_kitti
    plugin = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")
    out = tmp_path / "run"
    code, text = _run("run", "--plugin", plugin, "-m", "centroid", "--split", split, "--data-root", root, "--out", out)
    assert code == 0, text
    terminal = next(line for line in text.splitlines() if line.startswith("│") and any(c.isdigit() for c in line))
    terminal = [c.strip() for c in terminal.strip("│").split("│")]
    code, report = _run("report", out, "--no-plots", "--no-ci")  # the terminal prints the numbers alone
    assert code == 0, report

    def row(title: str) -> list[str]:
        section = report.split(f"## {title}")[1]
        line = next(line for line in section.splitlines() if line.startswith("| centroid"))
        return [c.strip() for c in line.strip("|").split("|")][1:]

    paper, iso, recall = row("Accuracy, paper"), row("Accuracy, isotropic"), row("Registration recall")
    compute = row("Compute")
    assert terminal == [*paper[:4], recall[0], iso[2], compute[0]]
    assert terminal[2] != "0.00"  # the centroid baseline's rotation error shows at this precision
