"""Rows that are not comparable are never ranked as if they were; `regbench compare`; the CD diagram."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy import stats as sps

from regbench.cli import main
from regbench.metrics.pose_error import THRESHOLD_PRESETS
from regbench.reports import build_report
from regbench.reports.paired import ReportOptions
from regbench.reports.tables import TABLES, Run, run_summary

from .report_data import split_config, synthetic_pairs, synthetic_run, write_run
from .test_reports import md_table

NO_CI = ReportOptions(ci=None)
PAPER = TABLES[0].title


def _run(run_id, method, n, seed, scale, split="sim", run_seed=0, **meta):
    run = synthetic_run(run_id, method, split_config(split), synthetic_pairs(n, seed, 0.05 * scale, 0.1 * scale),
                        seed=run_seed)
    return Run({**run.meta, **meta}, run.pairs)


def test_a_long_and_a_short_run_are_compared_on_their_common_pairs():
    long, short = _run("long", "icp", 50, 0, 1.0), _run("short", "gicp", 10, 1, 1.0)
    report = build_report([long, short], "md", options=NO_CI)
    first10 = Run(long.meta, long.pairs.iloc[:10])
    expected = run_summary(first10)["paper_rte_mae_cm"]
    assert md_table(report, PAPER).loc["icp", "sim<br>RTE (cm) MAE"].strip("* ≈") == f"{expected:.2f}"
    counts = md_table(report, "Pairs compared", index="row")
    assert counts.loc["icp", "pairs"] == "50" and counts.loc["icp", "compared"] == "10"
    assert counts.loc["icp", "left out"] == "40" and counts.loc["gicp", "left out"] == "0"
    # --pairs all: the rows are over different pairs, so nothing is ranked, and the report says so
    both = build_report([long, short], "md", options=ReportOptions(pairs="all", ci=None))
    assert "**" not in md_table(both, PAPER).to_string() and "not ranked" in both
    assert md_table(both, PAPER).loc["icp", "sim<br>RTE (cm) MAE"] == f"{run_summary(long)['paper_rte_mae_cm']:.2f}"


def test_seeds_of_one_method_are_one_row_mean_and_std():
    seeds = [_run(f"icp-s{s}", "icp", 20, 10 + s, 1.0, run_seed=s) for s in range(3)]
    other = [_run(f"dcp-s{s}", "dcp", 20, 20 + s, 3.0, run_seed=s) for s in range(3)]
    report = build_report([*seeds, *other], "md", options=NO_CI)
    table = md_table(report, PAPER)
    per_seed = [run_summary(r)["paper_rte_mae_cm"] for r in seeds]
    value, _, std = table.loc["icp (3 seeds)", "sim<br>RTE (cm) MAE"].strip("*").partition(" ± ")
    assert value == f"{np.mean(per_seed):.2f}" and std == f"{np.std(per_seed, ddof=1):.2f}"
    assert "dcp (3 seeds)" in table.index
    # the paired test pools the seeds' pairs, each seed's pairs matched to the same seed's
    rte = lambda runs: np.concatenate([r.pairs["rte_m"].to_numpy() for r in runs])  # noqa: E731
    assert sps.wilcoxon(rte(seeds) - rte(other)).pvalue < 0.05
    assert "*" not in table.loc["dcp (3 seeds)", "sim<br>RTE (cm) MAE"]
    # a run that repeats a seed of the row is still a conflict
    with pytest.raises(Exception, match="one run per split and seed"):
        build_report([*seeds, _run("icp-again", "icp", 20, 99, 1.0, run_seed=1)], "md")


def test_split_overrides_name_the_column_and_keep_published_numbers_apart():
    config = split_config("kitti", dataset="kitti")
    run = synthetic_run("pdn", "posdiffnet", config, synthetic_pairs(20, 0, 0.04, 0.15))
    run = Run({**run.meta, "command": run.meta["command"] + ["-s", "sequences=00"]}, run.pairs)
    report = build_report([run], "md", published=["posdiffnet_aaai24:kitti_training"])
    table = md_table(report, PAPER)
    assert any(c.startswith("kitti [sequences=00]<br>") for c in table.columns)
    assert not any("†" in name for name in table.index)
    recorded = Run({**run.meta, "recipe": {"split_overrides": [["frames", "20"]]}}, run.pairs)  # as runs record it
    assert "kitti [frames=20]<br>" in build_report([recorded], "md", options=NO_CI)
    limited = Run({**run.meta, "command": run.meta["command"][:-2], "sessions": [{"limit": 10}]}, run.pairs)
    report = build_report([limited], "md", published=["posdiffnet_aaai24:kitti_training"])
    assert not any("†" in name for name in md_table(report, PAPER).index)
    assert "do not follow the published protocol (limited to 10 pairs (--limit)" in report
    whole = Run({**limited.meta, "sessions": [{"limit": None}]}, run.pairs)
    report = build_report([whole], "md", published=["posdiffnet_aaai24:kitti_training"])
    assert any("†" in name for name in md_table(report, PAPER).index)


def test_the_identitys_recall_is_printed_as_the_floor():
    run = _run("icp", "icp", 30, 0, 1.0)
    t = run.pairs[["gt_3", "gt_7", "gt_11"]].to_numpy()
    R = run.pairs[[f"gt_{k}" for k in (0, 1, 2, 4, 5, 6, 8, 9, 10)]].to_numpy().reshape(-1, 3, 3)
    angle = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    for preset, limits in (("geotransformer", THRESHOLD_PRESETS["geotransformer"]), ("custom", None)):
        from regbench.reports.thresholds import parse_thresholds

        limits = limits or parse_thresholds("rte=0.3,rre=2")
        expected = 100 * np.mean((np.linalg.norm(t, axis=1) < limits.trans_m) & (angle < limits.rot_deg))
        recall = md_table(build_report([run], "md", limits, options=NO_CI), TABLES[2].title)
        assert recall.loc["identity (floor)", "sim<br>RR (%)"] == f"*{expected:.1f}*", preset


def _pairs_with(rte: np.ndarray, rre: np.ndarray, ids: list[str]) -> pd.DataFrame:
    """Pairs whose isotropic errors are exactly ``rte`` / ``rre`` (a translation error along x, a yaw error)."""
    frame = synthetic_pairs(len(ids), 0, 0.01, 0.01)
    frame["pair_id"] = ids
    frame["rte_m"], frame["rre_deg"] = rte, rre
    return frame


def test_compare_two_runs_on_their_common_pairs(tmp_path):
    rng = np.random.default_rng(4)
    ids = [f"00/{i + 1:06d}-{i:06d}" for i in range(35)]
    rte_a, rre_a = rng.exponential(0.2, 35), rng.uniform(0.1, 2.0, 35)  # every pair a success
    rte_b, rre_b = rte_a * rng.uniform(1.0, 3.0, 35), rre_a * rng.uniform(0.5, 1.5, 35)
    rte_b[:6] = 5.0  # B misses six pairs A gets
    a = synthetic_run("A", "icp", split_config("sim"), _pairs_with(rte_a[:30], rre_a[:30], ids[:30]))
    b = synthetic_run("B", "dcp", split_config("sim"), _pairs_with(rte_b, rre_b, ids))
    for run in (a, b):
        write_run(tmp_path / run.run_id, run)
    result = CliRunner().invoke(main, ["compare", str(tmp_path / "A"), str(tmp_path / "B"), "--resamples", "500"])
    assert result.exit_code == 0, result.output
    text = result.output
    assert "30 common pairs" in text and "0 of A's, 5 of B's" in text
    lines = {line.split(" | ")[0].strip("| "): line for line in text.splitlines() if line.startswith("| ")}
    diff = float(lines["iso RTE (cm) MAE"].split(" | ")[3])
    assert diff == pytest.approx(100 * np.mean(rte_a[:30] - rte_b[:30]), abs=1e-3)
    p = sps.wilcoxon(rte_a[:30] - rte_b[:30]).pvalue
    assert "| Wilcoxon signed-rank | RTE | 30 |" in text and f"{p:.2g}" in text
    wins = (rte_a[:30] < rte_b[:30]).sum()
    assert f"| RTE | {wins} | {30 - wins - (rte_b[:30] < rte_a[:30]).sum()} | {(rte_b[:30] < rte_a[:30]).sum()} |" in text
    mcnemar = sps.binomtest(6, 6, 0.5).pvalue  # 6 discordant pairs, all A's: p = 2 / 2^6
    assert f"| exact McNemar | success | 30 | 6.0 | {mcnemar:.4f} |" in text
    assert f"regbench show {tmp_path / 'A'} 00/" in text and f"regbench show {tmp_path / 'B'} 00/" in text
    # no common pair: refused with one line
    c = synthetic_run("C", "dcp", split_config("sim"), _pairs_with(rte_b, rre_b, ids), seed=5)
    write_run(tmp_path / "C", c)
    refused = CliRunner().invoke(main, ["compare", str(tmp_path / "A"), str(tmp_path / "C")])
    assert refused.exit_code == 2 and "share no pair" in refused.output and "Traceback" not in refused.output


def test_report_thresholds_option(tmp_path):
    run = _run("icp", "icp", 20, 0, 1.0)
    write_run(tmp_path / "icp", run)
    ok = CliRunner().invoke(main, ["report", str(tmp_path / "icp"), "--thresholds", "rte=0.3,rre=2", "--no-plots",
                                   "--ci", "0.9", "--ci-style", "interval"])
    assert ok.exit_code == 0, ok.output
    assert "RTE < 0.3 m" in ok.output and "90 % percentile bootstrap" in ok.output and " [" in ok.output
    bad = CliRunner().invoke(main, ["report", str(tmp_path / "icp"), "--thresholds", "rte=0.3"])
    assert bad.exit_code == 2 and bad.output.startswith("error: --thresholds needs both")


def test_a_critical_difference_diagram_over_three_splits(tmp_path):
    from regbench.reports import write_plots

    runs = [synthetic_run(f"{m}-{s}", m, split_config(s), synthetic_pairs(20, 3 * i + j, 0.05 * 4**i, 0.1 * 4**i))
            for j, s in enumerate(("sim", "sim-noise", "sim-10m")) for i, m in enumerate(("icp", "gicp", "dcp"))]
    report = build_report(runs, "md", options=NO_CI)
    table = md_table(report, "Critical difference across splits: median RTE", index="Row")
    assert list(table.index) == ["icp", "gicp", "dcp"] and list(table["Average rank"]) == ["1.00", "2.00", "3.00"]
    assert "Friedman chi2 = 6.00" in report  # 12 * 3 / (3 * 4) * (1 + 4 + 9 - 12) = 6
    names = {p.name for p in write_plots(runs, tmp_path)}
    assert {"cd_iso_rte_median_cm.png", "cd_iso_rte_median_cm.svg"} <= names
    assert not any(name.startswith("cd_") for name in (p.name for p in write_plots(runs[:6], tmp_path / "two")))


def test_four_pairs_are_too_few_for_a_test_and_the_report_says_so():
    runs = [_run("a", "icp", 4, 0, 1.0), _run("b", "gicp", 4, 1, 3.0)]
    report = build_report(runs, "md", options=NO_CI)
    assert "n = 4: too few pairs for a test" in report
    table = md_table(report, PAPER)
    assert sum(cell.startswith("**") for cell in table["sim<br>RTE (cm) MAE"]) == 1  # the best, nothing claimed
