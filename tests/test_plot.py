"""Figures: one colour per row across figures, the tables' units, log scale where errors span decades, and
regbench plot's --methods, --log, --size and --format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.reports import load_runs
from regbench.reports.plots import ecdf_figures
from regbench.reports.style import PALETTE, spans_decades

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _run(*args) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


@pytest.fixture
def two_runs(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    dirs = []
    for method in ("identity", "centroid"):
        out = tmp_path / method
        code, text = _run("run", "--plugin", EXAMPLE, "-m", method, "--split", split, "--data-root", root,
                          "--out", out)
        assert code == 0, text
        dirs.append(out)
    return dirs


def test_spans_decades():
    assert spans_decades([1, 1, 1, 30]) and not spans_decades([1, 2, 3, 19])
    assert not spans_decades([np.nan, 0, -1]) and spans_decades([0.01, 0.02, 0.02, 5, np.nan])


def test_ecdf_figures_colour_rows_alike_in_the_tables_units(two_runs):
    runs = load_runs(two_runs)
    figures = dict(ecdf_figures(runs))
    colours = []
    for stem, unit in (("ecdf_tiny_rte", "(cm)"), ("ecdf_tiny_rre", "(deg)")):
        ax = figures[stem].axes[0]
        assert unit in ax.get_xlabel()
        lines = {line.get_label(): line.get_color() for line in ax.get_lines()}
        colours.append({label.split(" (n=")[0]: colour for label, colour in lines.items() if "(n=" in label})
        assert set(lines) >= {"identity (n=5)", "centroid (n=5)"}
    assert colours[0] == colours[1] == {"identity": PALETTE[0], "centroid": PALETTE[1]}  # table order
    # the identity's RTE is the pair's whole motion (50 cm), its RRE 0.57 deg: no decades, linear axes ...
    rte = figures["ecdf_tiny_rte"].axes[0]
    assert rte.get_xscale() == "linear"
    np.testing.assert_allclose(max(line.get_xdata().max() for line in rte.get_lines()[:1]),
                               100 * runs[0].pairs["rte_m"].max(), rtol=1e-9)  # cm
    # ... unless asked
    assert dict(ecdf_figures(runs, log=True))["ecdf_tiny_rte"].axes[0].get_xscale() == "log"


def test_regbench_plot_writes_the_format_and_size_asked(two_runs, tmp_path):
    from PIL import Image

    code, out = _run("plot", *two_runs, "--out", tmp_path / "p", "--size", "8x5", "--methods", "centroid")
    assert code == 0, out
    png = tmp_path / "p" / "ecdf_tiny_rte.png"
    assert str(png) in out and Image.open(png).size == (1200, 750)  # 150 dpi
    code, out = _run("plot", *two_runs, "--out", tmp_path / "pdf", "--format", "pdf", "--errors", "rre", "--log")
    assert code == 0, out
    [pdf] = list((tmp_path / "pdf").iterdir())
    assert pdf.name == "ecdf_tiny_rre.pdf" and pdf.read_bytes()[:4] == b"%PDF"
    for args, needle in [(["--methods", "gicp"], "no such row in these runs (rows: identity, centroid)"),
                         (["--size", "big"], "--size is WIDTHxHEIGHT")]:
        code, out = _run("plot", *two_runs, *args)
        assert code == 2 and needle in out and "Traceback" not in out, out
