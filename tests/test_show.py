"""``regbench show``: the image, the PLY files, the very pair the runner benchmarks, and clean errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.cli import main
from regbench.engine.runner import RunOptions, run
from regbench.runs.store import read_run

PERTURB = ["--perturb", "dropout:fraction=0.5", "--perturb", "outliers:count=10,on=target",
           "--perturb", "se3:mode=compose"]


def _show(*args: str):
    result = CliRunner().invoke(main, ["show", *args])
    return result.exit_code, result.output + (result.stderr if hasattr(result, "stderr") else "")


def _read_ply(path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(path))
    attrs = {k: cloud.point[k].numpy().reshape(-1) for k in cloud.point if k != "positions"}
    return cloud.point.positions.numpy(), attrs


def test_show_writes_the_image_and_the_clouds_in_their_original_order(tiny_kitti, tmp_path):
    from regbench.datasets import kitti

    root, split, _ = tiny_kitti
    out, clouds = tmp_path / "pair.png", tmp_path / "clouds"
    code, text = _show("--split", str(split), "--pair", "2", "--data-root", str(root), *PERTURB, "--seed", "4",
                       "--out", str(out), "--save-clouds", str(clouds))
    assert code == 0, text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    meta = json.loads((clouds / "meta.json").read_text())
    assert meta["pair_id"] == "00/000002-000003" and meta["seed"] == 4
    # pair 2: target frame 2 (3998 points), source frame 3 (3997 points), read back exactly
    scans = {side: kitti.read_bin(root / "sequences" / "00" / "velodyne" / f"{frame:06d}.bin")
             for side, frame in (("target", 2), ("source", 3))}
    for side, scan in scans.items():
        points, attrs = _read_ply(clouds / f"{side}_clean.ply")
        np.testing.assert_array_equal(points, scan[:, :3])
        np.testing.assert_allclose(attrs["intensity"], scan[:, 3])
        perturbed, _ = _read_ply(clouds / f"{side}_perturbed.ply")
        assert len(perturbed) == meta["points"][f"{side}_perturbed"]
    source, _ = _read_ply(clouds / "source_perturbed.ply")
    assert 0.45 < len(source) / 3997 < 0.55
    # dropout keeps the order: the perturbed source is a subsequence of the clean one (moved by the se3 draw)
    T = np.linalg.inv(np.array(meta["T_gt_clean"])) @ np.array(meta["T_gt_perturbed"])
    moved = source @ T[:3, :3].T + T[:3, 3]
    clean = scans["source"][:, :3]
    index = np.array([np.argmin(np.abs(clean - p).sum(axis=1)) for p in moved[:50]])
    assert (np.diff(index) > 0).all() and np.abs(clean[index] - moved[:50]).max() < 1e-3
    target, _ = _read_ply(clouds / "target_perturbed.ply")
    assert len(target) == meta["points"]["target_perturbed"]
    names = [r["name"] for r in meta["perturbations"]]
    assert names == ["dropout", "outliers", "se3"]
    assert meta["perturbations"][1]["target"]["added"] == 10
    assert '"name": "dropout"' in text  # the records are printed too


def test_show_draws_exactly_the_pair_the_runner_benchmarks(tiny_kitti, tmp_path):
    root, split, _ = tiny_kitti
    perturb = [PERTURB[k + 1] for k in range(0, len(PERTURB), 2)] + ["rain:rate=30"]
    run(RunOptions.make(method="identity", split=str(split), data_root=str(root), out=tmp_path / "run", threads=1,
                   seed=9, perturb=perturb))
    stored = json.loads(read_run(tmp_path / "run")[1].set_index("idx").loc[3, "meta"])
    code, text = _show("--split", str(split), "--pair", "3", "--data-root", str(root), "--seed", "9",
                       *[a for p in perturb for a in ("--perturb", p)], "--out", str(tmp_path / "p.png"),
                       "--save-clouds", str(tmp_path / "c"))
    assert code == 0, text
    shown = json.loads((tmp_path / "c" / "meta.json").read_text())["perturbations"]
    assert shown == stored["perturbations"]


def test_show_draws_both_views_in_the_splits_input_setting(tmp_path):
    """A *-synthetic-paper split gives every method 1024 points of each cloud: the clean view too (the clean
    split used to keep the input step's place in a chain it no longer had, and drew the full scans)."""
    code, text = _show("--split", "sim-synthetic-paper", "-s", "frames=3", "--pair", "0", "--out",
                       str(tmp_path / "p.png"), "--save-clouds", str(tmp_path / "c"))
    assert code == 0, text
    for side in ("source", "target"):
        for state in ("clean", "perturbed"):
            assert len(_read_ply(tmp_path / "c" / f"{side}_{state}.ply")[0]) == 1024, (side, state)


@pytest.mark.parametrize("args, needle", [
    (["--split", "tiny-splt", "--pair", "0"], "unknown split 'tiny-splt'"),
    (["--pair", "7"], "--pair 7 is out of range: split 'tiny' has 5 pairs (0..4)"),
    (["--pair", "-1"], "0-based pair index"),
    (["--pair", "0", "--perturb", "rain:rate=10mm"], "'mm' is not a unit of mm/h"),
    (["--pair", "0", "--extent", "0"], "--extent"),
])
def test_bad_input_is_a_one_line_error(tiny_kitti, tmp_path, args, needle):
    root, split, _ = tiny_kitti
    if "--split" not in args:
        args = ["--split", str(split), *args]
    code, text = _show(*args, "--data-root", str(root), "--out", str(tmp_path / "x.png"))
    assert code == 2, text
    assert "Traceback" not in text and any(line.startswith("error:") for line in text.splitlines())
    assert needle in text, text
    assert not (tmp_path / "x.png").exists()
