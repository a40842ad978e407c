"""Labels: set by `run --label` or `regbench label`, kept out of the run identity, naming table rows; sweep
folders as report input."""

from __future__ import annotations

import io
import json

import pandas as pd
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.engine.runner import RunOptions, run
from regbench.errors import RegbenchError
from regbench.reports import build_report, load_runs
from regbench.runs.discovery import expand_run_dirs
from regbench.runs.labels import LABEL_KEY, check_label, set_label
from regbench.runs.store import read_run

from .report_data import split_config, synthetic_pairs, synthetic_run, write_run
from .test_reports import md_table


def _run(root, split, out, label=None, **execution):
    return run(RunOptions.make("identity", str(split), data_root=str(root), label=label, out=out, threads=1,
                               **execution))


def test_a_label_names_the_run_but_not_its_identity(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    plain = _run(root, split, tmp_path / "plain")
    labelled = _run(root, split, tmp_path / "labelled", label="  identity, take two ")
    meta_plain, _ = read_run(plain.run_dir)
    meta_labelled, _ = read_run(labelled.run_dir)
    assert meta_labelled[LABEL_KEY] == "identity, take two" and LABEL_KEY not in meta_plain
    assert meta_labelled["fingerprint"] == meta_plain["fingerprint"]
    assert json.loads((labelled.run_dir / "summary.json").read_text())["meta"][LABEL_KEY] == "identity, take two"
    # a resume without --label keeps the label; both runs now fit in one table, as two rows
    _run(root, split, tmp_path / "labelled", resume=True)
    assert read_run(labelled.run_dir)[0][LABEL_KEY] == "identity, take two"
    table = md_table(build_report(load_runs([plain.run_dir, labelled.run_dir]), "md"), "Registration recall")
    assert list(table.index) == ["identity", "identity, take two"]


def test_two_unlabelled_runs_of_one_method_are_refused_with_the_way_out(tmp_path):
    config = split_config("sim")
    a = synthetic_run("pdn-full", "posdiffnet", config, synthetic_pairs(8, 0, 0.05, 0.1),
                      method_config={"use_windows": True, "k": 15})
    b = synthetic_run("pdn-nowin", "posdiffnet", config, synthetic_pairs(8, 1, 0.05, 0.1),
                      method_config={"use_windows": False, "k": 15})
    with pytest.raises(RegbenchError, match=r"pdn-full.*pdn-nowin.*use_windows=false.*regbench label RUN_DIR NAME"):
        build_report([a, b])
    dirs = [write_run(tmp_path / r.run_id, r) for r in (a, b)]
    code, out = _cli("report", *map(str, dirs), "--no-plots")
    assert code == 2 and "label them" in out and "Traceback" not in out
    assert _cli("label", str(dirs[1]), "w/o window")[0] == 0
    report = build_report(load_runs(dirs), "md")
    table = md_table(report, "Accuracy, paper convention (DCP / VCR-Net)")
    assert list(table.index) == ["posdiffnet", "w/o window"]
    runs_table = report[report.index("## Runs"):]
    assert "| pdn-nowin | w/o window | posdiffnet | sim |" in runs_table
    assert _cli("label", str(dirs[1]), "--clear")[0] == 0
    assert LABEL_KEY not in read_run(dirs[1])[0]
    with pytest.raises(RegbenchError, match="label them"):
        build_report(load_runs(dirs))


def test_label_after_the_fact_updates_the_summary_and_checks_the_name(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    result = _run(root, split, tmp_path / "r")
    fingerprint = read_run(result.run_dir)[0]["fingerprint"]
    assert set_label(result.run_dir, "identity on tiny") == "identity on tiny"
    meta = read_run(result.run_dir)[0]
    assert meta[LABEL_KEY] == "identity on tiny" and meta["fingerprint"] == fingerprint
    assert json.loads((result.run_dir / "summary.json").read_text())["meta"][LABEL_KEY] == "identity on tiny"
    for bad, message in (("", "empty"), ("two\nlines", "one line"), ("x" * 81, "at most 80")):
        with pytest.raises(RegbenchError, match=message):
            check_label(bad)
    code, out = _cli("label", str(tmp_path / "nowhere"), "x")
    assert code == 2 and "not a regbench run folder" in out
    code, out = _cli("label", str(result.run_dir))
    assert code == 2 and "--clear" in out
    code, out = _cli("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                     "--out", str(tmp_path / "bad"), "--label", " ")
    assert code == 2 and "must not be empty" in out and not (tmp_path / "bad").exists()


def test_a_sweep_folder_is_a_folder_of_runs(tmp_path):
    sweep = tmp_path / "sweep"
    runs = [synthetic_run(f"icp-{v}", "icp", split_config("sim"), synthetic_pairs(10, i, 0.02 * (i + 1), 0.1),
                          label=f"icp voxel_size={v:g}") for i, v in enumerate((0.25, 0.5, 1.0))]
    for run_ in runs:
        write_run(sweep / run_.run_id, run_)
    (sweep / "notes.txt").write_text("not a run")
    extra = write_run(tmp_path / "gicp", synthetic_run("gicp", "gicp", split_config("sim"),
                                                        synthetic_pairs(10, 9, 0.01, 0.1)))
    assert expand_run_dirs([sweep, extra]) == [sweep / "icp-0.25", sweep / "icp-0.5", sweep / "icp-1.0", extra]
    code, out = _cli("report", str(sweep), str(extra), "--format", "csv", "--no-plots")
    assert code == 0, out
    frame = pd.read_csv(io.StringIO(out))
    assert list(frame["row"]) == ["icp voxel_size=0.25", "icp voxel_size=0.5", "icp voxel_size=1", "gicp"]
    assert list(frame["label"].fillna("")) == ["icp voxel_size=0.25", "icp voxel_size=0.5", "icp voxel_size=1", ""]
    code, out = _cli("report", str(tmp_path / "notes"), "--no-plots")
    assert code == 2 and "does not exist" in out
    code, out = _cli("report", str(sweep / "notes.txt"), "--no-plots")
    assert code == 2 and "not a regbench run folder" in out


def _cli(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output
