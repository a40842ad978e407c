"""What a user sees: untrained learned methods said so, run messages, listings, data check, sweeps' --only."""

from __future__ import annotations

from pathlib import Path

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
