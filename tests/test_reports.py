"""Reports: table numbers against independent numpy, marks, formats, header, plots."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from regbench.errors import RegbenchError
from regbench.metrics.pose_error import DEFAULT_THRESHOLDS, THRESHOLD_PRESETS, pair_errors
from regbench.reports import Run, build_report, load_runs, write_plots
from regbench.reports.paired import ReportOptions
from regbench.reports.plots import ecdf
from regbench.reports.tables import TABLES, build_table, summary_frame
from regbench.runs.store import PairResult, Store

N = 20
FAILED = [0, 5, 9, 13]  # pairs of the "dcp" run on "sim" that fail and are scored at the identity initial guess
SCALES = {("icp", "sim"): 1.0, ("gicp", "sim"): 2.0, ("dcp", "sim"): 4.0, ("icp", "kitti"): 3.0, ("gicp", "kitti"): 1.0}
PROVENANCE = {"sim": "simulator", "kitti": "official"}
NO_CI = ReportOptions(ci=None)  # the numbers alone, as printed before intervals


def _transform(angles_zyx_deg: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = Rotation.from_euler("zyx", angles_zyx_deg, degrees=True).as_matrix()
    T[:, :3, 3] = t
    return T


def _ground_truth(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Angles (yaw, pitch, roll) and translations of the paper's synthetic SE(3) ranges."""
    rng = np.random.default_rng(seed)
    angles = np.stack([rng.uniform(0, 15, N), rng.uniform(0, 2, N), rng.uniform(0, 2, N)], axis=1)
    t = np.stack([rng.uniform(-1, 1, N), rng.uniform(-2, 2, N), rng.uniform(-0.5, 0.5, N)], axis=1)
    return angles, t


BASE = np.random.default_rng(1)
BASE_DT = BASE.normal(0.0, 0.05, (N, 3))  # metres
BASE_DR = BASE.normal(0.0, 0.1, (N, 3))  # degrees, small enough to stay away from Euler wrap and gimbal lock


def _pairs_frame(T_est: np.ndarray, T_gt: np.ndarray, failed: list[int], time_s: np.ndarray, mem_mb: np.ndarray,
                 provenance: str) -> pd.DataFrame:
    status = np.array(["ok"] * len(T_gt), dtype=object)
    status[failed] = "failed"
    frame = pd.DataFrame({"pair_id": [f"p{i:03d}" for i in range(len(T_gt))], "idx": np.arange(len(T_gt)),
                          "status": status, "error": [("boom" if s == "failed" else None) for s in status],
                          "gt_provenance": provenance})
    for prefix, T in (("est", T_est), ("gt", T_gt)):
        flat = T[:, :3, :4].reshape(len(T), 12)
        for k in range(12):
            frame[f"{prefix}_{k}"] = flat[:, k]
    for name, values in pair_errors(T_est, T_gt).items():
        frame[name] = values
    frame["time_s"], frame["mem_mb"] = time_s, mem_mb
    frame["info"], frame["meta"], frame["finished_at"] = None, None, 0.0
    return frame


def make_run(method: str, split: str, run_id: str | None = None, provenance: str | None = None,
             scale: float | None = None) -> tuple[Run, dict]:
    """A run with errors scale * BASE; returns it and the known truth (est/gt angles and translations)."""
    scale = scale or SCALES[(method, split)]
    gt_angles, gt_t = _ground_truth(0 if split == "sim" else 1)
    est_angles, est_t = gt_angles + scale * BASE_DR, gt_t + scale * BASE_DT
    failed = FAILED if (method, split) == ("dcp", "sim") else []
    est_angles[failed], est_t[failed] = 0.0, 0.0  # the identity initial guess
    time_s = 0.01 * scale + 0.001 * np.arange(N)
    mem_mb = 100.0 * scale + np.arange(N)
    T_est, T_gt = _transform(est_angles, est_t), _transform(gt_angles, gt_t)
    provenance = provenance or PROVENANCE[split]
    meta = {"run_id": run_id or f"{method}-{split}-0001", "method": method, "split": split,
            "split_description": f"{split} test pairs", "gt_provenance": provenance, "seed": 7,
            "created": "2024-01-01T00:00:00", "versions": {"regbench": "0.1.0"}, "threads": 2, "device": "cpu"}
    truth = {"T_est": T_est, "T_gt": T_gt, "dr": est_angles - gt_angles, "dt": est_t - gt_t, "failed": failed,
             "time_s": time_s, "mem_mb": mem_mb}
    return Run(meta, _pairs_frame(T_est, T_gt, failed, time_s, mem_mb, provenance)), truth


@pytest.fixture(scope="module")
def runs_and_truth():
    made = {key: make_run(*key) for key in SCALES}
    return [made[key][0] for key in SCALES], {key: made[key][1] for key in SCALES}


@pytest.fixture(scope="module")
def runs(runs_and_truth):
    return runs_and_truth[0]


def md_table(report: str, title: str, index: str = "Method") -> pd.DataFrame:
    """The Markdown table under ``## title`` as a frame of cell strings indexed by its ``index`` column."""
    lines = report.splitlines()
    start = lines.index(f"## {title}")
    rows = []
    for line in lines[start + 1:]:
        if line.startswith("## "):
            break
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip().strip("|").split(" | ")])
    header, body = rows[0], rows[2:]
    return pd.DataFrame(body, columns=header).set_index(index)


def test_paper_and_isotropic_numbers_match_numpy(runs, runs_and_truth):
    truth = runs_and_truth[1]
    summary = summary_frame(runs).set_index(["method", "split"])
    for key, known in truth.items():
        row = summary.loc[key]
        dt, dr = known["dt"], known["dr"]
        assert row["paper_rte_mae_cm"] == pytest.approx(100 * np.mean(np.abs(dt)), rel=1e-9)
        assert row["paper_rte_rmse_cm"] == pytest.approx(100 * np.sqrt(np.mean(dt**2)), rel=1e-9)
        assert row["paper_rre_mae_deg"] == pytest.approx(np.mean(np.abs(dr)), rel=1e-6)
        assert row["paper_rre_rmse_deg"] == pytest.approx(np.sqrt(np.mean(dr**2)), rel=1e-6)
        rte = np.linalg.norm(known["T_est"][:, :3, 3] - known["T_gt"][:, :3, 3], axis=1)
        relative = np.einsum("nji,njk->nik", known["T_est"][:, :3, :3], known["T_gt"][:, :3, :3])
        rre = np.degrees(Rotation.from_matrix(relative).magnitude())
        assert row["iso_rte_mae_cm"] == pytest.approx(100 * rte.mean(), rel=1e-9)
        assert row["iso_rte_median_cm"] == pytest.approx(100 * np.median(rte), rel=1e-9)
        assert row["iso_rre_rmse_deg"] == pytest.approx(np.sqrt(np.mean(rre**2)), rel=1e-5)
        ok = np.ones(N, bool)
        ok[known["failed"]] = False
        assert row["time_mean_s"] == pytest.approx(known["time_s"][ok].mean())
        assert row["mem_peak_gb"] == pytest.approx(known["mem_mb"][ok].max() / 1024)
    # and the Markdown prints them, in cm
    report = build_report(runs, "md", options=NO_CI)
    table = md_table(report, TABLES[0].title)
    icp = truth[("icp", "sim")]
    assert table.loc["icp", "sim<br>RTE (cm) MAE"] == f"**{100 * np.mean(np.abs(icp['dt'])):.2f}**"


def test_best_bold_and_rows_not_significantly_worse_marked(runs):
    """Per pair, gicp's errors are twice icp's and dcp's four times (every difference has one sign): the signed-
    rank test finds both worse than icp, so only icp is bold. In the recall, dcp fails 4 of 20 pairs that icp
    gets right: exact McNemar p = 2 / 2^4 = 0.125, so 80 % is not significantly worse than 100 % (bold, marked)."""
    report = build_report(runs, "md", options=NO_CI)
    table = md_table(report, TABLES[0].title)
    for stat in ("RTE (cm) MAE", "RTE (cm) RMSE", "RRE (deg) MAE", "RRE (deg) RMSE"):
        column = f"sim<br>{stat}"
        assert table.loc["icp", column].startswith("**") and table.loc["icp", column].endswith("**")
        assert "*" not in table.loc["gicp", column] and "*" not in table.loc["dcp", column]
        kitti = f"kitti<br>{stat}"  # gicp (scale 1) is best there
        assert table.loc["gicp", kitti].startswith("**") and "*" not in table.loc["icp", kitti]
    assert "<u>" not in report
    recall = md_table(report, TABLES[2].title)
    assert recall.loc["icp", "sim<br>RR (%)"] == recall.loc["gicp", "sim<br>RR (%)"] == "**100.0**"  # a tie
    assert recall.loc["dcp", "sim<br>RR (%)"] == "**80.0** ≈"
    assert "exact McNemar tests on success" in report and "Holm-corrected" in report


def test_recall_failed_pairs_and_ties(runs):
    report = build_report(runs, "md")
    recall = md_table(report, TABLES[2].title)
    # icp and gicp succeed on every pair (a tie: both bold); dcp fails 4 of 20 -> 80 %
    assert recall.loc["icp", "sim<br>RR (%)"].startswith("**100.0")
    assert recall.loc["gicp", "sim<br>RR (%)"].startswith("**100.0")
    assert recall.loc["dcp", "sim<br>RR (%)"].startswith("**80.0")
    compute = md_table(report, TABLES[3].title)
    assert compute.loc["dcp", "sim<br>Pairs failed"] == str(len(FAILED))
    assert compute.loc["dcp", "sim<br>Pairs total"] == str(N)
    assert compute.loc["icp", "sim<br>Pairs failed"] == "0"


def test_nan_is_never_marked_and_prints_a_dash(runs):
    summary = pd.DataFrame({"method": ["a", "b", "c"], "split": "s", "run_id": ["1", "2", "3"],
                            "rr_pct": [0.0, 50.0, 90.0], "te_cm": [np.nan, 7.0, 5.0], "re_deg": [np.nan, 0.2, 0.2]})
    values = build_table(summary, TABLES[2]).values.set_index(["row", "column"])
    assert values.loc[("a", "te_cm"), "mark"] == ""
    assert values.loc[("c", "te_cm"), "mark"] == "best"
    assert values.loc[("b", "te_cm"), "mark"] == ""  # without paired tests, only the best is marked
    assert values.loc[("b", "re_deg"), "mark"] == "" and values.loc[("c", "re_deg"), "mark"] == ""  # all equal
    assert values.loc[("c", "rr_pct"), "mark"] == "best" and values.loc[("b", "rr_pct"), "mark"] == ""
    all_failed = Run(runs[2].meta, runs[2].pairs.assign(status="failed"))  # no successful pair: TE / RE undefined
    recall = md_table(build_report([runs[0], runs[1], all_failed], "md", options=NO_CI), TABLES[2].title)
    assert recall.loc["dcp", "sim<br>TE (cm)"] == "–" and recall.loc["dcp", "sim<br>RR (%)"] == "0.0"
    assert recall.loc["icp", "sim<br>TE (cm)"].startswith("**")


def test_missing_method_split_leaves_blank_cells(runs):
    table = md_table(build_report(runs, "md"), TABLES[0].title)
    assert list(table.index) == ["icp", "gicp", "dcp"]
    assert all(table.loc["dcp", c] == "" for c in table.columns if c.startswith("kitti"))
    assert all(table.loc["dcp", c] != "" for c in table.columns if c.startswith("sim"))


def test_csv_parses_back_to_the_same_numbers(runs):
    text = build_report(runs, "csv")
    assert "**" not in text and "<u>" not in text
    parsed = pd.read_csv(io.StringIO(text)).set_index(["method", "split"])
    expected = summary_frame(runs).set_index(["method", "split"])
    assert sorted(parsed.index) == sorted(SCALES)
    for column in ("paper_rte_mae_cm", "paper_rre_rmse_deg", "iso_rte_median_cm", "rr_pct", "failed"):
        np.testing.assert_allclose(parsed[column].to_numpy(float), expected.loc[parsed.index, column].to_numpy(float),
                                   rtol=1e-12)
    assert parsed.loc[("dcp", "sim"), "failed"] == len(FAILED)
    assert parsed.loc[("icp", "kitti"), "gt_provenance"] == "official"


def test_latex_booktabs_with_marks(runs, runs_and_truth):
    renamed = [Run({**run.meta, "method": "small_gicp"}, run.pairs) if run.method == "gicp" else run for run in runs]
    text = build_report(renamed, "latex", options=NO_CI)
    best = 100 * np.mean(np.abs(runs_and_truth[1][("icp", "sim")]["dt"]))
    second = 100 * np.mean(np.abs(runs_and_truth[1][("gicp", "sim")]["dt"]))
    assert f"\\textbf{{{best:.2f}}}" in text
    assert f" & {second:.2f} & " in text  # significantly worse: plain
    assert "\\textbf{80.0}$^{\\approx}$" in text  # dcp's recall: not significantly worse
    assert "$\\pm$" in build_report(renamed, "latex")
    for piece in ("\\toprule", "\\midrule", "\\bottomrule", "\\multicolumn{4}{c}{sim}", "\\multicolumn{4}{c}{kitti}",
                  "\\cmidrule(lr){2-5}", "\\multicolumn{2}{c}{RRE ($^\\circ$)}", "\\textit{RMSE}", "small\\_gicp"):
        assert piece in text
    assert text.count("\\begin{tabular}") == 4 and text.count("\\end{tabular}") == 4
    assert text.startswith("%")


def test_header_names_convention_thresholds_provenance_and_runs(runs):
    thresholds = THRESHOLD_PRESETS["mac"]
    report = build_report(runs, "md", thresholds)
    for phrase in ("'zyx'", "(-180, 180]", "pairs x 3 axes", "initial guess", "GeoTransformer", thresholds.label(),
                   "`sim`: simulator", "`kitti`: official", "dcp-sim-0001", "gicp-kitti-0001"):
        assert phrase in report
    assert DEFAULT_THRESHOLDS.label() not in report
    latex = build_report(runs, "latex", thresholds)
    assert thresholds.label() in latex and "'zyx'" in latex


def test_disagreeing_provenance_is_reported(runs):
    other, _ = make_run("dcp", "kitti", provenance="icp-refined", scale=2.0)
    report = build_report([*runs, other], "md")
    assert "`kitti`: runs disagree: official (icp-kitti-0001, gicp-kitti-0001); icp-refined (dcp-kitti-0001)" in report


def test_duplicate_method_split_raises_unless_same_run(runs):
    again, _ = make_run("icp", "sim", run_id="icp-sim-0002")
    with pytest.raises(RegbenchError, match="icp-sim-0001.*icp-sim-0002"):
        build_report([*runs, again])
    with pytest.raises(RegbenchError, match="icp-sim-0002"):
        write_plots([*runs, again], "/nonexistent-never-written")
    assert build_report([*runs, runs[0]]) == build_report(runs)


def test_bad_format_and_no_runs(runs):
    with pytest.raises(RegbenchError, match="report format"):
        build_report(runs, "pdf")
    with pytest.raises(RegbenchError, match="no runs"):
        build_report([])


def test_load_runs_reads_the_store(tmp_path, runs):
    dirs = []
    for run in runs[:2]:
        run_dir = tmp_path / run.run_id
        with Store(run_dir) as store:
            store.write_meta(run.meta)
            for row in run.pairs.to_dict("records"):
                store.add(PairResult.from_values(row))
        dirs.append(run_dir)
    loaded = load_runs(dirs)
    assert [r.run_id for r in loaded] == [r.run_id for r in runs[:2]]
    assert build_report(loaded, "csv") == build_report(runs[:2], "csv")


def test_runs_in_folders_of_the_same_name_are_all_reported_and_a_folder_given_twice_once(tmp_path, runs):
    """runs/sim/dcp and runs/sim-noise/dcp: both are rows of the report (they were silently one), named by the
    path parts that tell them apart; the same folder named twice (a glob and its parent) is one run."""
    dirs = []
    for run, parent in zip(runs[:2], ("sim", "sim-noise")):
        run_dir = tmp_path / parent / "dcp"
        with Store(run_dir) as store:
            store.write_meta({**run.meta, "run_id": "dcp"})
            for row in run.pairs.to_dict("records"):
                store.add(PairResult.from_values(row))
        dirs.append(run_dir)
    loaded = load_runs([dirs[0], dirs[1], tmp_path / "sim" / ".." / "sim" / "dcp"])
    assert [r.run_id for r in loaded] == ["sim/dcp", "sim-noise/dcp"]
    assert [r.split for r in loaded] == [r.split for r in runs[:2]]
    text = build_report(loaded, "md")
    assert "| sim/dcp |" in text and "| sim-noise/dcp |" in text
    assert [r.run_id for r in load_runs(dirs[:1])] == ["dcp"]  # alone, a run keeps its folder's name


def test_ecdf_is_sorted_and_steps_from_1_over_n_to_1():
    values = np.array([3.0, np.nan, 1.0, 2.0, 2.0, 0.5])
    x, y = ecdf(values)
    np.testing.assert_array_equal(x, [0.5, 1.0, 2.0, 2.0, 3.0])
    np.testing.assert_allclose(y, np.arange(1, 6) / 5)
    assert np.all(np.diff(x) >= 0) and np.all(np.diff(y) > 0) and y[0] == pytest.approx(1 / 5) and y[-1] == 1.0
    x, y = ecdf(np.array([]))
    assert x.size == 0 and y.size == 0


def test_write_plots_png_and_svg_per_split_and_metric(tmp_path, runs):
    paths = write_plots(runs, tmp_path / "plots")
    names = sorted(p.name for p in paths)
    assert names == sorted(f"ecdf_{split}_{metric}.{ext}" for split in ("sim", "kitti")
                           for metric in ("rte", "rre") for ext in ("png", "svg"))
    for path in paths:
        data = path.read_bytes()
        assert len(data) > 1000
        if path.suffix == ".png":
            assert data[:8] == b"\x89PNG\r\n\x1a\n"
        else:
            assert b"<svg" in data[:2000]


def test_split_names_with_dots_keep_their_file_names(tmp_path, runs):
    run = Run({**runs[0].meta, "split": "sim-noise-0.25"}, runs[0].pairs)
    names = sorted(p.name for p in write_plots([run], tmp_path, thresholds=None))
    assert names == ["ecdf_sim-noise-0.25_rre.png", "ecdf_sim-noise-0.25_rre.svg",
                     "ecdf_sim-noise-0.25_rte.png", "ecdf_sim-noise-0.25_rte.svg"]


def test_importing_reports_stays_light():
    code = ("import sys, regbench.reports; "
            "print(any(m in sys.modules for m in ('pandas', 'matplotlib')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"



def test_one_split_name_run_with_different_parameters_gets_a_column_group_per_variant(runs):
    config = {"name": "sim", "description": "sim test pairs", "dataset": {"name": "sim", "frames": 100}, "perturb": []}
    plain = [Run({**run.meta, "split_config": config}, run.pairs) for run in runs]
    noisy = {**config, "perturb": [{"name": "gaussian", "sigma": 0.5, "on": "both"}]}
    icp_noisy = Run({**plain[0].meta, "run_id": "icp-sim-noisy", "split_config": noisy}, plain[1].pairs)
    report = build_report([plain[0], icp_noisy], "md", options=NO_CI)
    table = md_table(report, TABLES[0].title)
    variant = "sim [gaussian.sigma=0.5 gaussian.on=both]"
    assert list(table.index) == ["icp"]
    expected = summary_frame([plain[0], icp_noisy]).set_index("split")
    assert expected.loc[variant, "run_id"] == "icp-sim-noisy" and expected.loc["sim", "run_id"] == "icp-sim-0001"
    noisy_value = expected.loc[variant, "paper_rte_mae_cm"]
    assert table.loc["icp", f"{variant}<br>RTE (cm) MAE"].strip("*") == f"{noisy_value:.2f}"
    assert noisy_value == pytest.approx(summary_frame([plain[1]]).loc[0, "paper_rte_mae_cm"])  # gicp's pairs
    reworded = Run({**plain[1].meta, "split_config": {**config, "description": "edited"}}, plain[1].pairs)
    assert build_report([plain[0], reworded], "csv") == build_report(runs[:2], "csv")  # a description changes nothing


def test_the_variants_of_a_split_are_ordered_by_their_parameters_not_by_the_folders_names(runs):
    # A sweep's folders sort by their hashed names; its severity columns must still read 0, 0.05, 0.1, ..., 2.
    config = {"name": "sim", "dataset": {"name": "sim", "frames": 100}, "perturb": []}
    sigmas = [0.25, 2, 0.1, 0.5, 0.05]  # 2 after 0.5: numbers by value, not by their text
    noisy = [Run({**runs[0].meta, "run_id": f"icp-sim-{k:02d}",
                  "split_config": {**config, "perturb": [{"name": "gaussian", "sigma": sigma}]}}, runs[0].pairs)
             for k, sigma in enumerate(sigmas)]
    plain = Run({**runs[0].meta, "run_id": "icp-sim-99", "split_config": config}, runs[0].pairs)
    kitti = runs[3]  # given first: split names keep the order given
    gicp = Run({**runs[1].meta, "run_id": "gicp-sim-00", "split_config": noisy[0].meta["split_config"]}, runs[1].pairs)
    summary = summary_frame([kitti, *noisy, gicp, plain])
    table = build_table(summary, TABLES[0])
    assert table.splits == ["kitti", "sim"] + [f"sim [gaussian.sigma={s}]" for s in sorted(sigmas)]
    assert table.rows == ["icp", "gicp"]  # rows: first appearance among the runs, in that order
    # every number stays with its own run: gicp's at sigma 0.25 are gicp's pairs
    row = summary.set_index(["row", "split"]).loc[("gicp", "sim [gaussian.sigma=0.25]")]
    assert row["run_id"] == "gicp-sim-00"
    assert row["paper_rte_mae_cm"] == pytest.approx(summary_frame([runs[1]]).loc[0, "paper_rte_mae_cm"])


def test_provenance_comes_from_the_pairs_of_a_run_stopped_before_its_summary(runs):
    # An interrupted sim-synthetic run: its metadata still has the split's provenance, its pairs say synthetic.
    stopped = Run(runs[0].meta, runs[0].pairs.assign(gt_provenance="synthetic"))
    assert summary_frame([stopped]).loc[0, "gt_provenance"] == "synthetic"
    assert "`sim`: synthetic" in build_report([stopped], "md")


def test_plots_into_a_folder_that_cannot_be_made_are_a_clear_error(tmp_path, runs):
    (tmp_path / "file").write_text("")
    with pytest.raises(RegbenchError, match="cannot write plots"):
        write_plots(runs, tmp_path / "file" / "plots")
