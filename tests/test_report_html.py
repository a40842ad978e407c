"""The HTML report as a reader sees it in headless Chromium, and the LaTeX report through pdflatex."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.metrics.pose_error import DEFAULT_THRESHOLDS
from regbench.reports import build_report, load_runs
from regbench.reports.html import show_command, worst_pairs
from regbench.reports.tables import TABLES, summary_frame, unique_runs

from .browser import render
from .conftest import missing
from .report_data import split_config, synthetic_pairs, synthetic_run, write_run

PUBLISHED = "posdiffnet_aaai24:kitti_training,ablation_modules"


@pytest.fixture(scope="module")
def report_runs():
    kitti = split_config("kitti", dataset="kitti")
    runs = [synthetic_run("pdn-kitti", "posdiffnet", kitti, synthetic_pairs(30, 0, 0.04, 0.15, ("08", "09"))),
            synthetic_run("pdn-kitti-nowin", "posdiffnet", kitti, synthetic_pairs(30, 1, 0.05, 0.16, ("08", "09")),
                          label="w/o window", method_config={"use_windows": False}),
            synthetic_run("icp-kitti", "icp", kitti, synthetic_pairs(30, 2, 0.08, 0.2, ("08", "09"), failed=2))]
    for i, sigma in enumerate((0.25, 0.5)):
        runs.append(synthetic_run(f"icp-kitti-{sigma}", "icp",
                                  split_config("kitti", [{"name": "gaussian", "sigma": sigma, "on": "both"}],
                                               dataset="kitti"),
                                  synthetic_pairs(30, 3 + i, 0.08 * (1 + 3 * sigma), 0.2, ("08", "09"))))
    runs.append(synthetic_run("icp-10m", "icp", split_config("kitti-10m", protocol="distance", dataset="kitti"),
                              synthetic_pairs(30, 7, 0.3, 0.4, distance_m=(10, 25))))
    return unique_runs(runs)


def test_the_page_is_self_contained(report_runs):
    page = build_report(report_runs, "html", published=[PUBLISHED])
    assert page.startswith("<!DOCTYPE html>")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)
    assert "@import" not in page and "<link rel=\"stylesheet\"" not in page and "<img" not in page
    assert page.count("<svg") == page.count("<figure") == 2 + 2 * 4  # robustness + distance, two ECDFs per column group
    assert len(set(re.findall(r'\bid="([^"]+)"', page))) == len(re.findall(r'\bid="([^"]+)"', page))
    # the worst pairs of a run, with the command that draws one
    run = report_runs[2]
    worst = worst_pairs(run, DEFAULT_THRESHOLDS)
    score = np.fmax(run.pairs["rte_m"] / 2.0, run.pairs["rre_deg"] / 5.0)
    assert list(worst["idx"]) == list(run.pairs.loc[score.sort_values(ascending=False).index[:10], "idx"])
    assert show_command(run, 3) == "regbench show --split kitti --seed 0 --pair 3 --out icp-kitti_pair3.png"
    assert ("regbench show --split kitti --perturb gaussian:sigma=0.25,on=both --seed 0 --pair 0 --out "
            "icp-kitti-0.25_pair0.png") == show_command(report_runs[3], 0)
    # what a shell reads back is the recorded run's words, a data root with a space included
    import dataclasses
    import shlex

    recorded = ["regbench", "run", "-m", "icp", "--split", "my kitti.toml", "-s", "frames=4", "--data-root",
                "/data/KITTI odometry", "--gt-refine", "icp"]
    run = dataclasses.replace(run, meta={**run.meta, "command": recorded})
    assert shlex.split(show_command(run, 1)) == [
        "regbench", "show", "--split", "my kitti.toml", "-s", "frames=4", "-s", "gt.refine=icp", "--seed", "0",
        "--data-root", "/data/KITTI odometry", "--pair", "1", "--out", "icp-kitti_pair1.png"]


def test_the_report_reads_right_in_chromium(report_runs, tmp_path):
    out = tmp_path / "report.html"
    for run in report_runs:
        write_run(tmp_path / "runs" / run.run_id, run)
    result = CliRunner().invoke(main, ["report", str(tmp_path / "runs"), "--format", "html", "--out", str(out),
                                       "--published", PUBLISHED])
    assert result.exit_code == 0, result.output
    assert not (tmp_path / "report-plots").exists()  # the page carries its figures

    def sort_by_rte(page):  # the kitti group's RTE MAE (every row has one there)
        page.click(f"table[data-table=paper] thead tr.sort th:nth-child({2 + len(TABLES[0].columns)})")

    facts = render(out, screenshot=tmp_path / "report.png", pdf=tmp_path / "report.pdf", actions=sort_by_rte)
    assert facts.console_errors == []
    assert facts.requests == [out.resolve().as_uri()]  # nothing else was asked for, let alone sent out
    assert facts.title == "regbench report"
    # every figure is drawn, with a real size
    assert len(facts.figures) == 10 and all(w > 200 and h > 100 for w, h in facts.figures)
    # the paper-convention table, sorted by the first split's RTE MAE: measured rows with our numbers...
    summary = summary_frame(load_runs([tmp_path / "runs"]))  # the folder's runs, in name order
    first_split = summary["split"].iloc[0]
    assert first_split == "kitti-10m"  # icp-10m comes first by name
    summary = summary.set_index(["row", "split"])
    rows = facts.tables["paper"]
    measured = {r[0]: r for r in rows if "†" not in r[0]}
    assert set(measured) == {"posdiffnet", "w/o window", "icp"}
    column = TABLES[0].columns[0]
    for name, cells in measured.items():
        expected = summary.loc[(name, first_split), column.key] if (name, first_split) in summary.index else None
        assert cells[1].split(" ±")[0] == ("" if expected is None else f"{expected:.{column.decimals}f}")
    k = len(TABLES[0].columns)
    for name in ("posdiffnet", "w/o window", "icp"):  # the kitti group comes second
        value, _, half = measured[name][1 + k].removesuffix(" ≈").partition(" ± ")
        assert value == f"{summary.loc[(name, 'kitti'), column.key]:.{column.decimals}f}" and float(half) > 0
    values = [float(r[1 + k].split(" ")[0]) for r in rows]
    assert values == sorted(values)  # the click sorted it, published rows among the measured ones
    # ...and the paper's, as printed
    published = {r[0]: r for r in rows if "†" in r[0]}
    assert published["PosDiffNet † (KITTI-trained)"][1 + k:1 + 2 * k] == ["3.97", "6.44", "0.15", "0.23"]
    assert published["w/o window † (ablation: modules)"][1 + k] == "4.34"
    assert "robustness_gaussian.sigma_kitti" in facts.tables and "distance_kitti-10m" in facts.tables
    assert [r[1] for r in facts.tables["sequences_kitti"]][:2] == ["08", "09"]
    screenshot = (tmp_path / "report.png").read_bytes()
    assert screenshot[:8] == b"\x89PNG\r\n\x1a\n" and len(screenshot) > 50_000
    pdf = (tmp_path / "report.pdf").read_bytes()
    assert pdf[:5] == b"%PDF-" and len(re.findall(rb"/Type\s*/Page[^s]", pdf)) >= 3


def pdflatex() -> str:
    path = shutil.which("pdflatex")
    if not path:
        missing("REGBENCH_REQUIRE_LATEX", "pdflatex is missing (apt-get install texlive-latex-recommended)")
    return path


def test_the_latex_report_compiles_with_booktabs(report_runs, tmp_path):
    odd = synthetic_run("odd", "icp", split_config("kitti", dataset="kitti"), synthetic_pairs(10, 9, 0.1, 0.2),
                        label="w/o ODE & 50% of #pairs_x ~ {café}")
    text = build_report([*report_runs, odd], "latex", published=[PUBLISHED])
    (tmp_path / "report.tex").write_text(text, encoding="utf-8")
    (tmp_path / "main.tex").write_text("\\documentclass{article}\n\\usepackage[utf8]{inputenc}\n"
                                       "\\usepackage{booktabs}\n\\usepackage[a4paper,landscape,margin=1cm]{geometry}\n"
                                       "\\begin{document}\n\\input{report.tex}\n\\end{document}\n")
    done = subprocess.run([pdflatex(), "-interaction=nonstopmode", "-halt-on-error", "main.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:]
    assert (tmp_path / "main.pdf").read_bytes()[:5] == b"%PDF-"
    log = (tmp_path / "main.log").read_text(errors="replace")
    assert "Undefined control sequence" not in log and "Missing $ inserted" not in log
    assert text.count("\\begin{table}") == 4 + 1 + 1 + 3  # results; robustness; distance; a sequence table per kitti group


def test_the_critical_difference_diagram_renders_in_chromium(tmp_path):
    runs = [synthetic_run(f"{m}-{s}", m, split_config(s), synthetic_pairs(20, 3 * i + j, 0.05 * 4**i, 0.1 * 4**i))
            for j, s in enumerate(("sim", "sim-noise", "sim-10m")) for i, m in enumerate(("icp", "gicp", "dcp"))]
    for run in runs:
        write_run(tmp_path / "runs" / run.run_id, run)
    out = tmp_path / "report.html"
    result = CliRunner().invoke(main, ["report", str(tmp_path / "runs"), "--format", "html", "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = out.read_text()
    assert page.count('aria-label="Critical difference') == 2  # by recall and by median RTE
    assert "Holm-corrected" in page and "percentile bootstrap" in page
    facts = render(out)
    assert facts.console_errors == [] and facts.requests == [out.resolve().as_uri()]
    assert len(facts.figures) == 2 + 2 * 3 and all(w > 200 and h > 80 for w, h in facts.figures)
    ranks = {row[0]: row[1] for row in facts.tables["cd_iso_rte_median_cm"]}
    assert ranks == {"icp": "1.00", "gicp": "2.00", "dcp": "3.00"}
    assert sorted((r[0], r[3]) for r in facts.tables["pairs"]) == sorted(
        (s, "20") for s in ("sim", "sim-noise", "sim-10m") for _ in range(3))  # every row compared on its 20 pairs
