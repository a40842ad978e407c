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
    # asked for explicitly: no warning before the run, the row still marked
    code, text = _run("run", "-m", "dcp", *DCP_TINY, "-o", "checkpoint=random", "--split", split, "--data-root",
                      root, "--limit", "1", "--out", tmp_path / "asked")
    assert code == 0 and "warning: dcp runs with" not in text and "1 of 1 pairs ran with random" in text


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
