"""3DMatch / 3DLoMatch: fragments + gt.log / gt.info in the benchmark's layouts, the listed pairs, and the
covariance-based registration recall against an independent computation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench import se3
from regbench.datasets.threedmatch import ThreeDMatchDataset, read_gt_info, read_gt_log, write_gt
from regbench.errors import ConfigError, DataError, DataWarning
from regbench.metrics.indoor import covariance_error
from regbench.split import Split

from .indoor_reference import IndoorPair, registration_recall

SCENE = "7-scenes-redkitchen"


def _fragment_poses(n: int) -> list[np.ndarray]:
    return [se3.make_T(se3.rot_z(0.2 * k) @ se3.rot_x(0.05 * k), [0.3 * k, 0.1 * k, 0.02 * k]) for k in range(n)]


def _sigma(rng) -> np.ndarray:
    A = rng.normal(size=(6, 6))
    return A @ A.T + 6 * np.eye(6)


def write_3dmatch(root: Path, scene: str = SCENE, n: int = 5, lo: bool = False, seed: int = 0) -> dict:
    """Fragments of one room seen from n poses; gt.log pairs (i, j) with T = inv(W_i) W_j (j into i)."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    room = np.concatenate([np.c_[rng.uniform(0, 4, (600, 2)), np.zeros(600)],
                           np.c_[np.zeros(600), rng.uniform(0, 4, 600), rng.uniform(0, 2.5, 600)]])
    poses = _fragment_poses(n)
    (root / scene).mkdir(parents=True, exist_ok=True)
    for k, W in enumerate(poses):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(se3.apply(se3.inv(W), room[k * 10:])))
        o3d.io.write_point_cloud(str(root / scene / f"cloud_bin_{k}.ply"), pcd)
    pairs = [(0, 1), (0, 2), (0, 3), (1, 3), (2, 4), (3, 4)]
    log = [(i, j, n, se3.inv(poses[i]) @ poses[j]) for i, j in pairs]
    info = [(i, j, n, _sigma(rng)) for i, j in pairs]
    gt_dir = root / "3DLoMatch" / scene if lo else root / f"{scene}-evaluation"
    gt_dir.mkdir(parents=True, exist_ok=True)
    write_gt(gt_dir / "gt.log", log)
    write_gt(gt_dir / "gt.info", info)
    return {"poses": poses, "log": log, "info": info, "gt_dir": gt_dir}


def test_gt_files_round_trip(tmp_path):
    made = write_3dmatch(tmp_path)
    log = read_gt_log(made["gt_dir"] / "gt.log")
    assert [(i, j, n) for i, j, n, _ in log] == [(i, j, n) for i, j, n, _ in made["log"]]
    np.testing.assert_allclose([T for *_, T in log], [T for *_, T in made["log"]], atol=1e-11)
    info = read_gt_info(made["gt_dir"] / "gt.info")
    np.testing.assert_allclose(info[(1, 3)], made["info"][3][3], rtol=1e-11)


def test_listed_pairs_skip_consecutive_and_align_the_fragments(tmp_path):
    made = write_3dmatch(tmp_path)
    split = Split("3dmatch", data_root=tmp_path)
    specs = split.pairs()
    assert [(s.target_frame, s.source_frame) for s in specs] == [(0, 2), (0, 3), (1, 3), (2, 4)]
    assert all(s.gt_provenance == "official (gt.log)" for s in specs)
    ds: ThreeDMatchDataset = split.dataset
    for spec in specs:
        target, source = ds.load(SCENE, spec.target_frame), ds.load(SCENE, spec.source_frame)
        shift = 10 * (spec.source_frame - spec.target_frame)  # fragment k sees room[10 k:]
        np.testing.assert_allclose(se3.apply(spec.T_gt, source.points.astype(np.float64)),
                                   target.points[shift:], atol=1e-4)
    np.testing.assert_allclose(ds.covariance(SCENE, 2, 4), made["info"][4][3], rtol=1e-11)
    every = Split("3dmatch", {"skip_consecutive": "false"}, data_root=tmp_path).pairs()
    assert len(every) == 6


def test_3dlomatch_ground_truth_folder(tmp_path):
    write_3dmatch(tmp_path)
    write_3dmatch(tmp_path, lo=True, seed=1)
    ds = Split("3dlomatch", data_root=tmp_path).dataset
    assert ds.gt_dir(SCENE) == tmp_path / "3DLoMatch" / SCENE
    assert ds.sequences() == [SCENE]


def test_3dmatch_has_no_poses_of_its_own(tmp_path):
    write_3dmatch(tmp_path)
    with pytest.raises(DataError, match="use protocol 'listed'"):
        Split("3dmatch", {"protocol": "consecutive"}, data_root=tmp_path).pairs()
    kitti_like = tmp_path / "k.toml"
    kitti_like.write_text('[dataset]\nname = "kitti"\n[protocol]\nname = "listed"\n')
    from .conftest import write_kitti

    write_kitti(tmp_path / "kitti", seq="10")
    with pytest.raises(ConfigError, match="lists no pairs of its own"):
        Split(str(kitti_like), data_root=tmp_path / "kitti").pairs()


@pytest.mark.parametrize("content, needle", [
    ("0 2 5\n1 0 0 0\n0 1 0 0\n", "not a multiple of 5"),
    ("0 2 5\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1\n", "finite 4x4 matrix"),
    ("0 2 5\n2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not rigid"),
])
def test_corrupt_gt_log_is_a_clear_error(tmp_path, content, needle):
    made = write_3dmatch(tmp_path)
    (made["gt_dir"] / "gt.log").write_text(content)
    with pytest.raises(DataError, match=needle):
        Split("3dmatch", data_root=tmp_path).pairs()


def test_missing_ground_truth_shows_the_layout(tmp_path):
    (tmp_path / SCENE).mkdir()
    with pytest.raises(DataError, match="no 3DMatch scene with a gt.log") as info:
        Split("3dmatch", data_root=tmp_path).pairs()
    assert "cloud_bin_<k>.ply" in str(info.value)


# ---------------------------------------------------------------- covariance recall

def _independent_error(T_est, T_gt, sigma) -> float:
    """Quaternion from the rotation's axis and angle (not from the matrix entries), w >= 0 by construction."""
    E = np.linalg.inv(T_gt) @ T_est
    R = E[:3, :3]
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-12 else np.zeros(3)
    xi = np.r_[E[:3, 3], np.sin(angle / 2) * axis]
    return float(xi @ sigma @ xi) / sigma[0, 0]


def test_covariance_error_matches_an_independent_computation():
    rng = np.random.default_rng(5)
    for _ in range(50):
        T_gt = se3.make_T(se3.euler_zyx_to_R(*rng.uniform(-np.pi, np.pi, 3)), rng.normal(size=3))
        noise = se3.make_T(se3.euler_zyx_to_R(*rng.normal(0, 0.3, 3)), rng.normal(0, 0.2, 3))
        sigma = _sigma(rng)
        T_est = T_gt @ noise
        assert covariance_error(T_est, T_gt, sigma) == pytest.approx(_independent_error(T_est, T_gt, sigma),
                                                                     rel=1e-9, abs=1e-12)
    assert covariance_error(T_gt, T_gt, sigma) == pytest.approx(0.0, abs=1e-20)
    # the sign of the quaternion is fixed (w >= 0): a rotation by ~360 deg is no error at all
    near_full = se3.make_T(se3.rot_z(2 * np.pi - 1e-9))
    assert covariance_error(near_full, np.eye(4), np.eye(6)) < 1e-15


def test_registration_recall_is_averaged_per_scene():
    rng = np.random.default_rng(6)
    sigma = np.eye(6)
    good, bad = np.eye(4), se3.make_T(t=[0.5, 0, 0])
    pairs = [IndoorPair("a", 0, 2, good, np.eye(4), sigma), IndoorPair("a", 0, 3, good, np.eye(4), sigma),
             IndoorPair("a", 1, 3, bad, np.eye(4), sigma), IndoorPair("a", 2, 3, bad, np.eye(4), sigma),  # j-i=1
             IndoorPair("b", 0, 5, bad, np.eye(4), sigma)]
    result = registration_recall(pairs)
    assert result["scenes"] == {"a": pytest.approx(2 / 3), "b": 0.0}
    assert result["rr"] == pytest.approx((2 / 3 + 0) / 2)  # not the pooled 2 / 4
    assert (result["pairs"], result["registered"]) == (4, 2)
    # threshold: an error of exactly 0.19 m in x with Sigma = I passes, 0.21 m fails
    edge = [IndoorPair("c", 0, 2, se3.make_T(t=[x, 0, 0]), np.eye(4), sigma) for x in (0.19, 0.21)]
    assert registration_recall(edge)["scenes"]["c"] == 0.5
    assert np.isnan(registration_recall([])["rr"]) and rng is not None


def test_a_3dmatch_run_stores_the_covariance_recall_and_reports_it(tmp_path):
    """End to end: the worker scores each pair's covariance error, summary.json and the report carry the recall,
    and it equals registration_recall computed independently from the stored transforms."""
    from regbench.engine.runner import RunOptions, run
    from regbench.reports import build_report, load_runs
    from regbench.runs.store import matrices, read_run

    made = write_3dmatch(tmp_path / "3dm")
    sigma = {(i, j): s for i, j, _, s in made["info"]}
    result = run(RunOptions.make(method="identity", split="3dmatch", data_root=str(tmp_path / "3dm"),
                            out=tmp_path / "run", threads=1))
    _, df = read_run(result.run_dir)
    assert df["indoor_err_m2"].notna().all()
    est, gt = matrices(df, "est"), matrices(df, "gt")
    expected = registration_recall(
        IndoorPair(SCENE, int(p.split("/")[1][:6]), int(p.split("/")[1][7:]), est[k], gt[k],
                   sigma[(int(p.split("/")[1][:6]), int(p.split("/")[1][7:]))])
        for k, p in enumerate(df["pair_id"]))
    assert result.summary["metrics"]["indoor"]["rr"] == pytest.approx(expected["rr"])
    assert result.summary["metrics"]["indoor"]["pairs"] == expected["pairs"] > 0
    report = build_report(load_runs([result.run_dir]))
    assert "## Registration recall, 3DMatch convention" in report
    assert f"{100 * expected['rr']:.1f}" in report.split("3DMatch convention")[1].split("##")[0]


def test_an_outdoor_report_has_no_indoor_table(tiny_kitti, tmp_path):
    from regbench.engine.runner import RunOptions, run
    from regbench.reports import build_report, load_runs

    root, split, _ = tiny_kitti
    result = run(RunOptions.make(method="identity", split=str(split), data_root=str(root), out=tmp_path / "r", threads=1))
    assert "indoor" not in result.summary["metrics"]
    assert "3DMatch convention" not in build_report(load_runs([result.run_dir]))


def test_pairs_with_missing_fragments_count_as_misses(tmp_path):
    """GeoTransformer's denominator: a gt.log pair whose fragment is absent is a miss, unless dropped."""
    from click.testing import CliRunner

    from regbench.cli import main
    from regbench.runs.store import read_run

    write_3dmatch(tmp_path / "data")
    (tmp_path / "data" / SCENE / "cloud_bin_4.ply").unlink()  # pair (2, 4) loses its source
    with pytest.warns(DataWarning, match="1 gt.log pair.*counted as misses"):
        specs = Split("3dmatch", data_root=tmp_path / "data").pairs()
    assert [(s.target_frame, s.source_frame) for s in specs] == [(0, 2), (0, 3), (1, 3), (2, 4)]
    assert specs[-1].info == {"missing": "fragment cloud_bin_4.ply is missing"}
    with pytest.warns(DataWarning, match="skipped"):
        assert len(Split("3dmatch", {"missing_fragments": "drop"}, data_root=tmp_path / "data").pairs()) == 3
    from regbench.reports.tables import load_runs, run_summary

    rr = {}
    for rule, pairs in (("miss", 4), ("drop", 3)):
        out = tmp_path / rule
        result = CliRunner().invoke(main, ["run", "--method", "icp-p2l", "--split", "3dmatch", "--data-root",
                                           str(tmp_path / "data"), "-s", f"missing_fragments={rule}",
                                           "--out", str(out)])
        assert result.exit_code == 0, result.output
        meta, df = read_run(out)
        assert len(df) == pairs
        if rule == "miss":
            row = df[df["pair_id"] == f"{SCENE}/000002-000004"].iloc[0]
            assert row["status"] == "failed" and row["error"].startswith("not evaluated: fragment cloud_bin_4")
        report = CliRunner().invoke(main, ["report", str(out), "--no-plots"])
        assert report.exit_code == 0, report.output
        assert ("count as misses" if rule == "miss" else "were left out") in report.output
        rr[rule] = run_summary(load_runs([out])[0])["indoor_rr_pct"]
    # the same registered pairs over the published 4 pairs, or over the 3 present
    assert rr["drop"] > 0 and 4 * rr["miss"] == pytest.approx(3 * rr["drop"])
