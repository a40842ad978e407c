"""regbench rescore: a plugin metric's columns for the pairs already stored, from their stored transforms."""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from regbench.cli import main
from regbench.runs.store import matrices, read_run

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
METHOD, METRIC = str(EXAMPLES / "my_baseline.py"), str(EXAMPLES / "rpe_metric.py")


def _run(*args) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def test_rescore_adds_a_plugin_metric_to_a_finished_run_and_resumes(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run_dir = tmp_path / "run"
    code, out = _run("run", "--plugin", METHOD, "-m", "centroid", "--split", split, "--data-root", root,
                     "--out", run_dir)
    assert code == 0, out
    _, df = read_run(run_dir)
    est, gt = matrices(df, "est"), matrices(df, "gt")
    expected = 100 * np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1) / np.linalg.norm(gt[:, :3, 3], axis=1)
    assert np.ptp(expected) > 0

    code, out = _run("rescore", run_dir, "--plugin", METRIC)
    assert code == 0, out
    assert f"rpe: {len(expected)} pairs scored" in out and "regbench report" in out
    with open(run_dir / "pairs.csv", newline="") as f:
        np.testing.assert_allclose([float(r["rpe_pct"]) for r in csv.DictReader(f)], expected, rtol=1e-9)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert abs(summary["metrics"]["rpe"]["mean_pct"] - expected.mean()) < 1e-9
    meta, _ = read_run(run_dir)
    [record] = meta["rescored"]
    assert record["metric"] == "rpe" and record["scored"] == len(expected) and record["source"].endswith("rpe_metric.py")
    code, report = _run("report", run_dir, "--plugin", METRIC, "--no-plots")
    assert code == 0 and f"{expected.mean():.2f}" in report.split("## Relative translation error")[1]

    # an interrupted rescore: two pairs lost their value; only they are scored again
    with sqlite3.connect(run_dir / "results.sqlite") as db:
        db.execute("UPDATE pairs SET rpe_pct = NULL WHERE idx < 2")
    code, out = _run("rescore", run_dir, "--plugin", METRIC)
    assert code == 0 and f"rpe: 2 pairs scored, {len(expected) - 2} already had a value" in out
    _, df = read_run(run_dir)
    np.testing.assert_allclose(df["rpe_pct"].to_numpy(float), expected, rtol=1e-9)


def test_rescore_refuses_what_needs_the_scans_and_bad_input(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    run_dir = tmp_path / "run"
    assert _run("run", "-m", "identity", "--split", split, "--data-root", root, "--out", run_dir,
                "--limit", "1")[0] == 0
    for args, needle in [(["--metric", "indoor"], "needs what only a run has"),
                         (["--metric", "compute"], "needs what only a run has"),
                         (["--metric", "rppe"], "rpe"),  # unknown: suggestions (after a plugin is loaded)
                         ([], "name the metrics to compute")]:
        extra = ["--plugin", METRIC] if args[:2] == ["--metric", "rppe"] else []
        code, out = _run("rescore", run_dir, *extra, *args)
        assert code == 2 and "Traceback" not in out and needle in out, out
    code, out = _run("rescore", tmp_path / "nope", "--plugin", METRIC)
    assert code == 2 and "does not exist" in out
