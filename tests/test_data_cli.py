"""``regbench data check`` / ``regbench data pairs``, ``run --gt-refine`` and the split listing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.datasets import kitti, pairlist

from .conftest import write_kitti
from .test_boreas import write_boreas
from .test_generic import write_generic
from .test_protocols import _poses_only_kitti
from .test_threedmatch import write_3dmatch


@pytest.fixture(autouse=True)
def _no_user_config(tmp_path, monkeypatch):
    monkeypatch.setenv("REGBENCH_CONFIG", str(tmp_path / "no-config.toml"))
    for name in ("KITTI", "BOREAS", "3DMATCH", "GENERIC"):
        monkeypatch.delenv(f"REGBENCH_{name}_ROOT", raising=False)


def _run(*args: str):
    result = CliRunner().invoke(main, list(args), env={"COLUMNS": "250"})  # rich tables: no truncated names
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def test_check_a_good_kitti_root(tiny_kitti):
    root, _, _ = tiny_kitti
    code, out = _run("data", "check", "kitti", "--data-root", str(root))
    assert code == 0, out
    assert "no problems found" in out and "│ 00 " in out and "│ 6 " in out


def test_check_reports_mismatches_corrupt_files_and_the_layout(tiny_kitti):
    root, _, _ = tiny_kitti
    velodyne = root / "sequences" / "00" / "velodyne"
    scan = velodyne / "000002.bin"
    scan.write_bytes(scan.read_bytes()[:-4])
    kitti.write_bin(velodyne / "000009.bin", np.zeros((3, 3)), np.zeros(3))
    (root / "sequences" / "01").mkdir()
    code, out = _run("data", "check", "kitti", "--data-root", str(root))
    assert code == 1, out
    assert "problem: 00: 1 corrupt or misnamed scan(s)" in out and "000002.bin" in out
    assert "problem: 00: 1 scan(s) beyond the last pose (frame 9 and on)" in out
    assert "problem: 01: pose file not found" in out and "problem: 01: calibration file not found" in out
    assert "expected KITTI odometry layout" in out and "Traceback" not in out


def test_check_without_a_root_names_the_three_ways(tmp_path):
    code, out = _run("data", "check", "boreas")
    assert code == 2 and "error: no boreas data root" in out
    assert "--data-root" in out and "REGBENCH_BOREAS_ROOT" in out and "[data_roots] boreas" in out
    code, out = _run("data", "check", "kitti", "--data-root", str(tmp_path / "nowhere"))
    assert code == 1 and "does not exist" in out
    code, out = _run("data", "check", "kitty", "--data-root", str(tmp_path))
    assert code == 2 and "Did you mean 'kitti'" in out


def test_check_boreas_3dmatch_and_generic_roots(tmp_path):
    write_boreas(tmp_path / "boreas", frames=3)
    code, out = _run("data", "check", "boreas", "--data-root", str(tmp_path / "boreas"))
    assert code == 0 and "boreas-2021-09-14-20-00" in out, out
    write_3dmatch(tmp_path / "3dm")
    code, out = _run("data", "check", "3dmatch", "--data-root", str(tmp_path / "3dm"))
    assert code == 0 and "3DMatch/7-scenes-redkitchen" in out, out
    write_generic(tmp_path / "gen" / "a", ["000000.bin", "000001.bin"])
    code, out = _run("data", "check", "generic", "--data-root", str(tmp_path / "gen"))
    assert code == 0 and "poses.txt" in out, out
    (tmp_path / "boreas" / "boreas-2021-09-14-20-00" / "calib" / "T_applanix_lidar.txt").write_text("1 2 3\n")
    code, out = _run("data", "check", "boreas", "--data-root", str(tmp_path / "boreas"))
    assert code == 1 and "corrupt calibration file" in out


def test_data_pairs_from_poses_alone(tiny_kitti, tmp_path, monkeypatch):
    root, split, _ = tiny_kitti
    monkeypatch.setattr(kitti, "read_bin", lambda *a, **k: pytest.fail("a scan was read"))
    out = tmp_path / "tiny.pairs"
    code, text = _run("data", "pairs", "--split", str(split), "--data-root", str(root), "--out", str(out))
    assert code == 0, text
    assert "5 pairs written" in text and "ground truth: official" in text
    entries = pairlist.read(out)
    assert [(e.seq, e.target, e.source) for e in entries] == [("00", k, k + 1) for k in range(5)]
    header = out.read_text().splitlines()[:4]
    assert header[0] == pairlist.MAGIC and header[1].startswith("# split: tiny")


def test_data_pairs_refines_when_the_split_says_so_and_no_refine_keeps_official(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    out = tmp_path / "refined.pairs"
    code, text = _run("data", "pairs", "--split", str(split), "--data-root", str(root), "-s", "gt_refine=icp",
                      "-s", "stop=3", "--out", str(out))
    assert code == 0, text
    refined = pairlist.read(out)
    assert len(refined) == 2 and all(e.provenance.startswith("icp-refined (cached;") for e in refined)
    code, text = _run("data", "pairs", "--split", str(split), "--data-root", str(root), "-s", "gt_refine=icp",
                      "-s", "stop=3", "--no-refine", "--out", str(out))
    assert code == 0 and all(e.provenance == "official" for e in pairlist.read(out))


def test_data_pairs_kitti_10m_on_the_real_poses(shared_kitti, tmp_path):
    root = _poses_only_kitti(shared_kitti, tmp_path)
    out = tmp_path / "kitti-10m.pairs"
    code, text = _run("data", "pairs", "--split", "kitti-10m", "--data-root", str(root), "--no-refine",
                      "--out", str(out))
    assert code == 2 and "missing folder" in text and "velodyne" in text  # no scans: say so, unless --poses-only
    code, text = _run("data", "pairs", "--split", "kitti-10m", "--data-root", str(root), "--no-refine",
                      "--poses-only", "--out", str(out))
    assert code == 0, text
    assert len(pairlist.read(out)) == 555


def test_run_gt_refine_reaches_every_pair(tiny_kitti, tmp_path):
    from regbench.runs.store import read_run

    root, split, _ = tiny_kitti
    code, out = _run("run", "--method", "identity", "--split", str(split), "--data-root", str(root),
                     "--gt-refine", "icp", "--limit", "2", "--out", str(tmp_path / "run"))
    assert code == 0, out
    meta, df = read_run(tmp_path / "run")
    assert meta["gt_provenance"].startswith("icp-refined") and meta["split_config"]["gt"]["refine"] == "icp"
    assert len(df) == 2 and df["gt_provenance"].str.startswith("icp-refined (cached;").all()


def test_list_splits_names_the_real_data_splits():
    code, out = _run("list", "splits")
    assert code == 0
    for name in ("kitti", "kitti-noise", "kitti-synthetic", "kitti-10m", "boreas-sunny", "boreas-night",
                 "boreas-rain", "boreas-snow", "boreas-snow-synthetic", "3dmatch", "3dlomatch"):
        assert name in out


def test_builtin_real_splits_resolve(tmp_path):
    """Every built-in split parses and builds its parameters (against a fixture of its dataset)."""
    from regbench.split import Split, builtin_splits

    write_kitti(tmp_path / "kitti", seq="10")
    roots = {"kitti": tmp_path / "kitti", "boreas": tmp_path / "boreas", "3dmatch": tmp_path / "3dm"}
    (tmp_path / "boreas").mkdir()
    (tmp_path / "3dm").mkdir()
    for name in builtin_splits():
        if name.startswith("sim"):
            continue
        dataset = name.split("-")[0].replace("3dlomatch", "3dmatch")
        split = Split(name, data_root=roots[dataset])
        assert split.resolved()["name"] == name and split.description
    assert Split("kitti-10m", data_root=roots["kitti"]).gt.refine == "icp"
    assert Split("kitti-10m", data_root=roots["kitti"]).protocol.exclude == ("08/000058-000015",)
    assert Path(str(Split("kitti", data_root=roots["kitti"]).dataset.root)) == roots["kitti"]


@pytest.mark.parametrize("name", ["3dmatch", "boreas", "generic"])
def test_check_an_empty_root_is_a_problem(tmp_path, name):
    code, out = _run("data", "check", name, "--data-root", str(tmp_path))
    assert code != 0 and "problem:" in out, out
