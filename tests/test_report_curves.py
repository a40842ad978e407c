"""Robustness series, distance bins and per-sequence numbers, against numpy over the stored transforms."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.reports import build_report, write_plots
from regbench.reports.curves import distance_frame, robustness_frame, robustness_series, sequence_frame
from regbench.reports.tables import unique_runs
from regbench.runs.store import matrices

from .report_data import split_config, synthetic_pairs, synthetic_run
from .test_reports import md_table


def _noise(sigma: float, clip: float = 0.0) -> list[dict]:
    return [{"name": "gaussian", "sigma": sigma, "clip": clip, "on": "both"}]


def _errors(run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RTE (m), RRE (deg) and success, from the stored 3x4 transforms alone."""
    T_est, T_gt = matrices(run.pairs, "est"), matrices(run.pairs, "gt")
    rte = np.linalg.norm(T_est[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    cos = (np.einsum("nij,nij->n", T_est[:, :3, :3], T_gt[:, :3, :3]) - 1) / 2
    rre = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    ok = (run.pairs["status"] == "ok").to_numpy()
    return rte, rre, ok & (rte < 2.0) & (rre < 5.0)


@pytest.fixture(scope="module")
def noise_runs():
    runs = []
    for m, (method, scale) in enumerate((("icp", 1.0), ("posdiffnet", 0.5))):
        runs.append(synthetic_run(f"{method}-clean", method, split_config("sim"),
                                  synthetic_pairs(40, 10 * m, 0.05 * scale, 0.1 * scale, failed=2)))
        for i, sigma in enumerate((0.5, 0.25, 1.5)):  # out of order on purpose
            name = "sim-noise" if sigma == 0.25 else "sim"
            runs.append(synthetic_run(f"{method}-{sigma}", method, split_config(name, _noise(sigma)),
                                      synthetic_pairs(40, 10 * m + i + 1, 0.05 * scale * (1 + 4 * sigma),
                                                      0.1 * scale * (1 + sigma), failed=int(4 * sigma))))
    # not part of the series: another dataset, and a run whose noise differs in two parameters
    runs.append(synthetic_run("icp-kitti", "icp", split_config("kitti", _noise(0.5), dataset="kitti"),
                              synthetic_pairs(40, 99, 0.05, 0.1)))
    runs.append(synthetic_run("icp-clipped", "icp", split_config("sim", _noise(0.7, clip=0.3)),
                              synthetic_pairs(40, 98, 0.05, 0.1)))
    return runs


def test_a_noise_sweep_is_one_series_with_the_clean_split_first(noise_runs):
    series = robustness_series(noise_runs)
    assert len(series) == 1
    s = series[0]
    assert s.parameter == "gaussian.sigma" and s.base == "sim" and s.clean == {"icp-clean", "posdiffnet-clean"}
    frame = robustness_frame(s)
    assert list(frame["row"]) == ["icp"] * 4 + ["posdiffnet"] * 4
    assert list(frame["x"]) == [0.0, 0.25, 0.5, 1.5] * 2
    assert list(frame["clean"]) == [True, False, False, False] * 2
    by_id = {run.run_id: run for run in unique_runs(noise_runs)}
    for record in frame.to_dict("records"):
        rte, rre, success = _errors(by_id[record["run_id"]])
        assert record["rr_pct"] == pytest.approx(100 * success.mean())
        assert record["iso_rte_median_cm"] == pytest.approx(100 * np.median(rte), rel=1e-9)
        assert record["iso_rre_median_deg"] == pytest.approx(np.median(rre), rel=1e-6)
    assert frame.loc[1, "split"] == "sim-noise" and frame.loc[3, "split"] == "sim [gaussian.sigma=1.5 gaussian.clip=0]"


def test_the_series_is_a_table_in_the_report_and_a_figure_beside_it(noise_runs, tmp_path):
    report = build_report(noise_runs, "md")
    table = md_table(report, "Robustness to gaussian.sigma on sim", "Row").reset_index()
    assert list(table["gaussian.sigma"][:4]) == ["0 (clean)", "0.25", "0.5", "1.5"]
    frame = robustness_frame(robustness_series(noise_runs)[0])
    assert list(table["median RTE (cm)"]) == [f"{v:.2f}" for v in frame["iso_rte_median_cm"]]
    names = {p.name for p in write_plots(noise_runs, tmp_path)}
    assert {"robustness_gaussian.sigma_sim.png", "robustness_gaussian.sigma_sim.svg"} <= names
    # the clipped run is its own column group, named by what differs
    assert "sim [gaussian.sigma=0.7 gaussian.clip=0.3]" in report


def test_error_against_distance_bins_by_the_ground_truth_translation():
    config = split_config("kitti-10m", protocol="distance", dataset="kitti")
    runs = [synthetic_run("icp-10m", "icp", config, synthetic_pairs(60, 1, 0.3, 0.3, distance_m=(10, 30))),
            synthetic_run("gicp-10m", "gicp", config, synthetic_pairs(60, 2, 0.1, 0.2, distance_m=(10, 30)))]
    frame = distance_frame(unique_runs(runs), bins=4)
    distances = np.concatenate([np.linalg.norm(r.pairs[["gt_3", "gt_7", "gt_11"]].to_numpy(), axis=1) for r in runs])
    edges = np.quantile(distances, [0, 0.25, 0.5, 0.75, 1.0])
    assert len(frame) == 8 and frame.groupby("row", sort=False)["pairs"].sum().tolist() == [60, 60]
    np.testing.assert_allclose(frame["lo_m"][:4], edges[:4]) and np.testing.assert_allclose(frame["hi_m"][:4], edges[1:])
    icp = runs[0]
    rte, _, success = _errors(icp)
    d = np.linalg.norm(icp.pairs[["gt_3", "gt_7", "gt_11"]].to_numpy(), axis=1)
    last = (d >= edges[3]) & (d <= edges[4])
    row = frame[(frame["row"] == "icp")].iloc[3]
    assert row["pairs"] == last.sum()
    assert row["iso_rte_median_cm"] == pytest.approx(100 * np.median(rte[last]))
    assert row["rr_pct"] == pytest.approx(100 * success[last].mean())
    assert "## Error against pair distance, split kitti-10m" in build_report(runs, "md")
    assert "Error against pair distance" not in build_report([synthetic_run("a", "icp", split_config("sim"),
                                                                            synthetic_pairs(10, 0, 0.1, 0.1))], "md")


def test_per_sequence_numbers_where_a_split_spans_sequences():
    run = synthetic_run("icp-kitti", "icp", split_config("kitti", dataset="kitti"),
                        synthetic_pairs(30, 4, 0.1, 0.2, sequences=("08", "09", "10")))
    frame = sequence_frame(unique_runs([run]))
    assert list(frame["sequence"]) == ["08", "09", "10"] and list(frame["pairs"]) == [10, 10, 10]
    rte, rre, _ = _errors(run)
    seq = run.pairs["pair_id"].str[:2].to_numpy()
    for record in frame.to_dict("records"):
        mask = seq == record["sequence"]
        assert record["iso_rte_median_cm"] == pytest.approx(100 * np.median(rte[mask]))
        assert record["iso_rre_median_deg"] == pytest.approx(np.median(rre[mask]), rel=1e-6)
    single = synthetic_run("icp-one", "icp", split_config("sim"), synthetic_pairs(10, 5, 0.1, 0.2))
    assert sequence_frame(unique_runs([single])).empty


def test_curve_numbers_are_the_metrics_own():
    import numpy as np

    from regbench.metrics.pose_error import THRESHOLD_PRESETS
    from regbench.reports.curves import curve_numbers
    from regbench.reports.tables import Run, run_summary

    from .report_data import split_config, synthetic_pairs, synthetic_run

    run = synthetic_run("r", "icp", split_config("sim"), synthetic_pairs(40, 3, 0.8, 3.0, failed=4))
    mask = np.arange(40) % 3 != 0
    for limits in THRESHOLD_PRESETS.values():
        ours = curve_numbers(run.pairs, limits, mask)
        theirs = run_summary(Run(run.meta, run.pairs[mask]), limits)
        assert ours == {k: theirs[k] for k in ours}


def test_a_curve_joins_points_over_the_same_pairs_only():
    """A 50-pair clean run and 10-pair noisy runs: every point of the series is over the 10 pairs they share."""
    from regbench.metrics.pose_error import THRESHOLD_PRESETS
    from regbench.reports.curves import curve_numbers, on_common_pairs
    from regbench.reports.tables import Run

    clean = synthetic_run("clean", "icp", split_config("sim"), synthetic_pairs(50, 0, 0.05, 0.1))
    noisy = [synthetic_run(f"n{s}", "icp", split_config("sim", [{"name": "gaussian", "sigma": s}]),
                           synthetic_pairs(10, 1 + i, 0.05 * (1 + s), 0.1)) for i, s in enumerate((0.1, 0.5))]
    series = on_common_pairs(robustness_series([clean, *noisy])[0])
    frame = robustness_frame(series)
    assert list(frame["pairs"]) == [10, 10, 10]
    first10 = curve_numbers(clean.pairs.iloc[:10], THRESHOLD_PRESETS["geotransformer"])
    assert frame.loc[frame["clean"], "iso_rte_median_cm"].iloc[0] == first10["iso_rte_median_cm"]
    assert "| icp | 0 (clean) | sim | " in build_report([clean, *noisy], "md") and "| 10 |" in build_report(
        [clean, *noisy], "md")
    assert isinstance(series.points[0][1], Run)
