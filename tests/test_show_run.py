"""regbench show RUN_DIR PAIR_ID: the source moved by the stored estimate and by the ground truth over the target."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from regbench import se3
from regbench.cli import main
from regbench.datasets import kitti
from regbench.runs.store import PairResult, read_run

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "my_baseline.py")


def _run(*args) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


@pytest.fixture
def centroid_run(tiny_kitti, tmp_path):
    root, split, poses = tiny_kitti
    run_dir = tmp_path / "run"
    code, out = _run("run", "--plugin", EXAMPLE, "-m", "centroid", "--split", split, "--data-root", root,
                     "--out", run_dir)
    assert code == 0, out
    return root, run_dir, poses


def test_show_draws_the_estimate_and_the_ground_truth_of_a_stored_pair(centroid_run, tmp_path):
    import open3d as o3d

    root, run_dir, poses = centroid_run
    _, df = read_run(run_dir)
    row = df.iloc[2].to_dict()
    code, out = _run("show", run_dir, row["pair_id"], "--clouds", "ply", "--out", tmp_path / "shown")
    assert code == 0, out
    assert f"RTE {100 * row['rte_m']:.2f} cm, RRE {row['rre_deg']:.3f} deg" in out
    image = tmp_path / "shown" / "00_000002-000003.png"
    assert image.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the clouds, checked against the fixture's own scans and poses and the stored estimate
    scans = root / "sequences" / "00" / "velodyne"
    target = kitti.read_bin(scans / "000002.bin")[:, :3].astype(np.float64)
    source = kitti.read_bin(scans / "000003.bin")[:, :3].astype(np.float64)
    T_gt = se3.inv(poses[2]) @ poses[3]
    T_est = PairResult.from_values(row).T_est
    assert not np.allclose(T_est, T_gt, atol=1e-3)  # the centroid baseline is not exact: the files differ

    def read(name: str) -> np.ndarray:
        return np.asarray(o3d.io.read_point_cloud(str(tmp_path / "shown" / "00_000002-000003" / name)).points)

    np.testing.assert_allclose(read("target.ply"), target, atol=1e-4)
    np.testing.assert_allclose(read("source_gt.ply"), se3.apply(T_gt, source), atol=1e-4)
    np.testing.assert_allclose(read("source_est.ply"), se3.apply(T_est, source), atol=1e-4)
    # by idx, as the report lists them; into RUN_DIR/show by default
    code, out = _run("show", run_dir, "2")
    assert code == 0 and (run_dir / "show" / "00_000002-000003.png").is_file(), out


def test_show_worst_ranks_as_the_report(centroid_run):
    _, run_dir, _ = centroid_run
    _, df = read_run(run_dir)
    score = np.fmax(df["rte_m"] / 2.0, df["rre_deg"] / 5.0).to_numpy()
    expected = df["pair_id"].to_numpy()[np.argsort(-score, kind="stable")[:2]]
    code, out = _run("show", run_dir, "--worst", "2")
    assert code == 0, out
    titled = [line.split(" / ")[1].split(" ")[0] for line in out.splitlines() if " / " in line]
    assert titled == list(expected)
    assert (run_dir / "show" / f"worst01_{expected[0].replace('/', '_')}.png").is_file()


@pytest.mark.parametrize("args, needle", [
    (["nope-pair"], "has no pair 'nope-pair'"),
    ([], "name the pairs to draw"),
    (["--worst", "0"], "--worst must be >= 1"),
    (["0", "--split", "sim"], "with RUN_DIR the pair is the run's own"),
    (["0", "--view"], "--view needs a display"),
])
def test_show_run_bad_input_is_one_line(centroid_run, monkeypatch, args, needle):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    _, run_dir, _ = centroid_run
    code, out = _run("show", run_dir, *args)
    assert code == 2 and "Traceback" not in out and needle in out, out


def test_the_html_reports_worst_pairs_command_draws_the_pair(centroid_run, tmp_path):
    import html
    import re
    import shlex

    _, run_dir, _ = centroid_run
    code, out = _run("report", run_dir, "--format", "html", "--out", tmp_path / "r.html")
    assert code == 0, out
    page = (tmp_path / "r.html").read_text()
    assert "5 worst pairs of 5" in page
    commands = [html.unescape(c) for c in re.findall(r'<td class="cmd">(.*?)</td>', page)]
    assert commands and all(c.startswith(f"regbench show {run_dir.resolve()} 00/") for c in commands)
    code, out = _run(*shlex.split(commands[0])[1:], "--out", tmp_path / "drawn")
    assert code == 0 and "RTE" in out and list((tmp_path / "drawn").glob("*.png")), out
