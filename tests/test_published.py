"""The shipped PosDiffNet tables against the paper's LaTeX source, and their place in reports."""

from __future__ import annotations

import tomllib
from importlib import resources

import pytest

from regbench.errors import RegbenchError
from regbench.metrics.pose_error import THRESHOLD_PRESETS
from regbench.reports import build_report
from regbench.reports.published import available, published_tables, published_values
from regbench.reports.tables import SUMMARY_KEYS

from .conftest import missing
from .paper_tables import PAPER_TEX, table_rows
from .report_data import split_config, synthetic_pairs, synthetic_run
from .test_reports import md_table


def _data() -> dict:
    return tomllib.loads((resources.files("regbench.reports") / "published" / "posdiffnet_aaai24.toml").read_text())


@pytest.fixture(scope="module")
def tex() -> str:
    if not PAPER_TEX.is_file():
        missing("REGBENCH_REQUIRE_SHARED_DATA", f"the paper's LaTeX source is missing at {PAPER_TEX}")
    return PAPER_TEX.read_text()


def test_every_numeric_table_of_the_paper_is_transcribed_value_for_value(tex):
    data = _data()
    labels_in_tex = {line.split("\\label{")[1].split("}")[0] for line in tex.splitlines()
                     if "\\label{tab:" in line or "\\label{stab:" in line}
    transcribed = {t["latex_label"] for t in data["tables"]}
    assert labels_in_tex - transcribed == {"stab:boreas"}  # the list of Boreas sequences has no numbers
    for table in data["tables"]:
        rows = table_rows(table["latex_label"], tex)
        ours = [(r.get("group", ""), r["row"], r["values"]) for r in table["rows"]]
        if table.get("transposed"):  # the LaTeX has one row per metric: compare column by column
            assert [c["name"] for c in table["columns"]] == [name for name, _ in rows], table["key"]
            assert [values for _, _, values in ours] == [list(v) for v in zip(*(vals for _, vals in rows))]
            continue
        assert len(ours) == len(rows), table["key"]
        for (group, row, values), (tex_name, tex_values) in zip(ours, rows):
            assert (f"{group} | {row}" if group else row) == tex_name, table["key"]
            assert values == tex_values, (table["key"], row)
            assert len(values) == len(table["columns"])


def test_the_transcription_says_what_each_number_is():
    data = _data()
    assert "AAAI 2024" in data["source"]["citation"]
    for table in data["tables"]:
        assert table["convention"] in ("paper", "recall-mac", "3dmatch-rr", "compute")
        for column in table["columns"]:
            assert column["unit"] in ("cm", "deg", "%", "s", "GB")
            if "metric" in column:
                assert column["metric"] in SUMMARY_KEYS
    values = published_values("posdiffnet_aaai24")
    pdn = {(v.table, v.column): v for v in values if v.row == "PosDiffNet"}
    assert pdn[("kitti_training", "KITTI RTE (cm) MAE")].value == 3.97
    assert pdn[("kitti_training", "KITTI RTE (cm) MAE")].split == "kitti"
    assert pdn[("kitti_10m", "TE (cm)")].text == "6.6" and pdn[("kitti_10m", "RR (%)")].metric == "rr_pct"
    dgr = next(v for v in values if v.table == "kitti_10m" and v.row == "DGR" and v.column == "TE (cm)")
    assert dgr.approximate and dgr.value == 32.0
    rain = {v.row: v for v in values if v.table == "boreas_weather" and v.group == "Rain" and v.column ==
            "RTE (cm) MAE"}
    assert rain["PosDiffNet"].split == "boreas-rain" and rain["PosDiffNet"].text == "4.56"
    # the full model of the ablations is the KITTI-trained row on KITTI, as the paper prints it
    full = [v.text for v in values if v.table == "ablation_modules" and v.row.startswith("full model")]
    assert full == [pdn[("kitti_training", f"KITTI {c}")].text for c in
                    ("RTE (cm) MAE", "RTE (cm) RMSE", "RRE (deg) MAE", "RRE (deg) RMSE")]


def test_published_rows_stand_beside_the_measured_ones_of_their_split():
    kitti = synthetic_run("pdn-kitti", "posdiffnet", split_config("kitti", dataset="kitti"),
                          synthetic_pairs(20, 0, 0.04, 0.15))
    nowin = synthetic_run("pdn-kitti-nowin", "posdiffnet", split_config("kitti", dataset="kitti"),
                          synthetic_pairs(20, 1, 0.05, 0.15), label="w/o window")
    sim = synthetic_run("icp-sim", "icp", split_config("sim"), synthetic_pairs(20, 2, 0.05, 0.1))
    report = build_report([kitti, nowin, sim], "md", published=["posdiffnet_aaai24:kitti_training,ablation_modules"])
    table = md_table(report, "Accuracy, paper convention (DCP / VCR-Net)")
    assert list(table.index[:3]) == ["posdiffnet", "w/o window", "icp"]
    assert table.loc["w/o window † (ablation: modules)", "kitti<br>RTE (cm) MAE"] == "*4.34*"
    assert table.loc["PosDiffNet † (KITTI-trained)", "kitti<br>RRE (deg) RMSE"] == "*0.23*"
    assert table.loc["PosDiffNet † (KITTI-trained)", "sim<br>RTE (cm) MAE"] == ""
    assert "Boreas (Sunny)" not in report  # Table 2's Boreas columns have no measured split here
    assert "reported in R. She" in report and "Table 6 (Ablation for the modules" in report
    assert "not measured here" in report
    # published numbers are never ranked: the measured best stays bold
    measured = [table.loc[r, "kitti<br>RTE (cm) MAE"] for r in ("posdiffnet", "w/o window")]
    assert sum(cell.startswith("**") and not cell.endswith("≈") for cell in measured) == 1
    # other tables and conventions get no published rows
    assert all("†" not in name for name in md_table(report, "Accuracy, isotropic convention (GeoTransformer)").index)


def test_recall_rows_need_the_papers_thresholds_and_the_paper_variant_of_a_split_counts():
    run = synthetic_run("icp-10m", "icp", split_config("kitti-10m-paper", protocol="distance", dataset="kitti"),
                        synthetic_pairs(20, 3, 0.1, 0.2, distance_m=(10, 15)))
    plain = build_report([run], "md", published=["posdiffnet_aaai24:kitti_10m"])
    assert "rerun with --thresholds mac" in plain
    assert "†" not in "".join(md_table(plain, "Registration recall").index)
    mac = build_report([run], "md", THRESHOLD_PRESETS["mac"], published=["posdiffnet_aaai24:kitti_10m"])
    recall = md_table(mac, "Registration recall")
    assert recall.loc["PosDiffNet † (10 m)", "kitti-10m-paper<br>RR (%)"] == "*99.8*"
    assert recall.loc["DGR † (10 m)", "kitti-10m-paper<br>TE (cm)"] == "*∼32*"
    latex = build_report([run], "latex", THRESHOLD_PRESETS["mac"], published=["posdiffnet_aaai24:kitti_10m"])
    assert "DGR $^\\dagger$ (10 m)" in latex and "\\textit{$\\sim$32}" in latex


def test_unknown_sets_and_tables_are_clear_errors():
    assert available() == ["posdiffnet_aaai24"]
    assert len(published_tables("posdiffnet_aaai24")) == 14
    with pytest.raises(RegbenchError, match="posdiffnet_aaai24"):
        published_values("posdiffnet_aaai23")
    with pytest.raises(RegbenchError, match="kitti_training"):
        published_values("posdiffnet_aaai24:kitti_trainig")


def test_the_ablation_rows_name_the_regbench_variant_that_makes_them():
    import shlex

    from regbench import config as cfg
    from regbench.registry import methods

    variants = {(v.table, v.row): v.variant for v in published_values("posdiffnet_aaai24") if v.variant}
    assert variants[("ablation_modules", "w/o window")] == "posdiffnet -o use_windows=false"
    assert len(variants) == 13
    for (table, row), variant in variants.items():
        words = shlex.split(variant)
        name, overrides = words[0], dict(w.split("=", 1) for w in words[2::2])
        assert words[1::2] == ["-o"] * len(overrides)
        config = cfg.build(methods.get(name).Config, overrides)  # a real method, options it accepts
        for key, value in overrides.items():
            assert str(getattr(config, key)).lower() == value, (table, row)


def test_a_whole_set_lists_the_tables_it_does_not_show_in_one_line(tiny_kitti, tmp_path):
    from click.testing import CliRunner

    from regbench.cli import main
    from regbench.reports.published import published_tables

    root, split, _ = tiny_kitti
    run_dir = tmp_path / "run"
    assert CliRunner().invoke(main, ["run", "-m", "identity", "--split", str(split), "--data-root", str(root),
                                     "--limit", "1", "--out", str(run_dir)]).exit_code == 0
    result = CliRunner().invoke(main, ["report", str(run_dir), "--no-plots", "--published", "posdiffnet_aaai24"])
    assert result.exit_code == 0, result.output
    notes = result.output.split("Published numbers:")[1].split("##")[0].strip().splitlines()
    keys = [t.key for t in published_tables("posdiffnet_aaai24")]
    assert notes == [f"- posdiffnet_aaai24: {len(keys)} tables for splits this report does not have, not shown: "
                     + ", ".join(keys)]
    result = CliRunner().invoke(main, ["report", str(run_dir), "--no-plots", "--published",
                                       "posdiffnet_aaai24:kitti_noise"])
    assert "posdiffnet_aaai24:kitti_noise (Table" in result.output and "none of which this report has" in result.output
