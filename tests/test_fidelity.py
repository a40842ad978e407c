"""The published protocols, checked against published data: the KITTI 10 m pairs against GeoTransformer's own
metadata (../shared/data/kitti/reference), the ICP-refined ground truth against the shared reference."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from regbench import se3
from regbench.split import Split

from .test_protocols import _poses_only_kitti


def _published_10m(shared_kitti: Path) -> dict[tuple[str, int, int], np.ndarray]:
    """(sequence, source, target) -> the published transform mapping the source scan into the target."""
    out = {}
    for line in (shared_kitti / "reference" / "kitti10m_test_geotransformer.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            f = line.split()
            out[(f[0], int(f[1]), int(f[2]))] = se3.from_3x4_row([float(v) for v in f[3:15]])
    return out


def test_kitti_10m_pairs_run_the_published_way_round(shared_kitti, tmp_path):
    """Same 555 pairs, same sources and targets as GeoTransformer's test.pkl, and each unrefined transform close
    to the published refined one. The refinement (and FCGF's fixed calibration, against sequence 00's here)
    moves a transform by centimetres, rarely more; a reversed pair would be off by its whole length (> 14 m)."""
    published = _published_10m(shared_kitti)
    assert len(published) == 555
    root = _poses_only_kitti(shared_kitti, tmp_path)
    pairs = Split("kitti-10m", {"gt.refine": "none"}, data_root=root, poses_only=True).pairs()
    ours = {(p.seq, p.source_frame, p.target_frame): p.T_gt for p in pairs}
    assert list(ours) == list(published)  # the same pairs, in the same order, each in the same direction
    assert all(source < target for _, source, target in ours)
    gap = np.array([np.linalg.norm(ours[k][:3, 3] - published[k][:3, 3]) for k in published])
    reversed_gap = np.array([np.linalg.norm(se3.inv(ours[k])[:3, 3] - published[k][:3, 3]) for k in published])
    assert np.median(gap) < 0.15 and np.percentile(gap, 95) < 0.5 and gap.max() < 3.0
    assert (reversed_gap > 5 * gap).all() and reversed_gap.min() > 10.0


def test_tables_print_with_the_papers_precision():
    """RTE / RRE two decimals; three on a split whose ground truth is synthetic; ranks follow the printed value."""
    import pandas as pd

    from regbench.reports.export import _grid
    from regbench.reports.tables import SUMMARY_KEYS, TABLES, build_table

    rows = []
    for split, provenance in (("real", "official"), ("moved", "synthetic")):
        for method, value in (("a", 1.23456), ("b", 1.23789), ("c", 2.0)):
            rows.append({"method": method, "split": split, "run_id": f"{method}-{split}", "gt_provenance": provenance,
                         **{key: value for key in SUMMARY_KEYS}, "rr_thresholds": ""})
    summary = pd.DataFrame(rows)
    for spec in TABLES[:3]:  # paper, isotropic, recall
        table = build_table(summary, spec)
        grid = [[re.sub(r"\*\*|</?u>", "", cell) for cell in cells] for _, cells in _grid(table, "md")]
        accuracy = [k for k, c in enumerate(spec.columns) if c.better == "lower"]
        k = accuracy[-1]
        real, moved = k, len(spec.columns) + k
        assert [row[real] for row in grid] == ["1.23", "1.24", "2.00"], spec.name
        assert [row[moved] for row in grid] == ["1.235", "1.238", "2.000"], spec.name
        marks = table.values[(table.values["column"] == spec.columns[k].key)].set_index(["row", "split"])["mark"]
        assert marks[("a", "real")] == "best" and marks[("a", "moved")] == "best"


def test_preprocessing_and_forward_pass_are_timed_apart(tiny_kitti, monkeypatch):
    """``time_s`` is the forward pass alone; ``info.prep_s`` the method's own preprocessing."""
    from regbench.core import Estimate
    from regbench.engine import worker
    from regbench.methods.base import Method
    from regbench.recipe import Recipe

    clock = [0.0]

    class Staged(Method):
        name = "staged"

        def prepare(self, source, target):
            clock[0] += 10.0
            return len(source)

        def register_prepared(self, source, target, prepared):
            clock[0] += 1.0
            assert prepared == len(source)
            return Estimate(np.eye(4), {})

        def model_facts(self):
            return {"parameters": 1234, "checkpoint_mb": 0.5}

    root, split, _ = tiny_kitti
    evaluator = worker.PairEvaluator(Recipe("identity", {}, str(split), {}, 0, data_root=str(root)))
    evaluator.method = Staged()
    evaluator.model_facts, evaluator.prepares = evaluator.method.model_facts(), True
    monkeypatch.setattr(worker.time, "perf_counter", lambda: clock[0])
    result = evaluator.evaluate(evaluator.split.pairs()[0])
    assert result.status == "ok" and result.info == {}
    assert {k: result.scores[k] for k in ("time_s", "prep_s", "parameters", "checkpoint_mb")} == \
        {"time_s": 1.0, "prep_s": 10.0, "parameters": 1234, "checkpoint_mb": 0.5}


def test_posdiffnet_times_its_pyramids_apart_whatever_the_pair_order():
    """PosDiffNet's voxel pyramids are its preprocessing, built afresh for every pair (never from the cache
    that the training loop uses), so a pair's two times do not depend on the pairs before it."""
    from regbench.methods.posdiffnet.method import PosDiffNetNoDiff

    rng = np.random.default_rng(0)
    cloud = (rng.normal(size=(600, 3)) * [10, 10, 1]).astype(np.float32)
    method = PosDiffNetNoDiff()
    method.warm_up()
    first = method.prepare(cloud, cloud)
    again = method.prepare(cloud, cloud)
    assert method._cache.hits == 0 and first[0] is not again[0]
    np.testing.assert_allclose(method.register_prepared(cloud, cloud, again).T, method.register(cloud, cloud).T,
                               atol=1e-6)
    facts = method.model_facts()
    assert facts["parameters"] == sum(p.numel() for p in method.model.parameters()) > 0
    assert facts["checkpoint_mb"] == method._weights_path.stat().st_size / 2**20 > 0


def test_compute_table_shows_the_forward_pass_preprocessing_and_model_size(tiny_kitti, tmp_path):
    from click.testing import CliRunner

    from regbench.cli import main
    from regbench.reports.tables import load_runs, run_summary

    root, split, _ = tiny_kitti
    runs = []
    for method in ("posdiffnet-nodiff", "icp"):
        out = tmp_path / method
        result = CliRunner().invoke(main, ["run", "--method", method, "--split", str(split), "--data-root", str(root),
                                           "--limit", "2", "--out", str(out)])
        assert result.exit_code == 0, result.output
        runs.append(out)
    learned, icp = (run_summary(run) for run in load_runs(runs))
    assert learned["params_m"] > 0 and learned["checkpoint_mb"] > 0 and learned["prep_mean_s"] > 0
    assert np.isnan(icp["params_m"]) and np.isnan(icp["checkpoint_mb"]) and np.isnan(icp["prep_mean_s"])
    report = CliRunner().invoke(main, ["report", *map(str, runs), "--no-plots"])
    assert report.exit_code == 0 and "Forward (s) mean" in report.output and "Params (M)" in report.output


def test_about_n_pairs_thins_adjacent_frames_evenly():
    """``about = N``: adjacent frames of a sequence thinned to every k-th, k = round((F - 1) / N)."""
    from regbench.datasets.protocols import ConsecutiveParams, consecutive
    from regbench.errors import ConfigError

    frames = list(range(9000))  # a 15-minute Boreas drive at 10 Hz
    pairs = consecutive(frames, np.zeros((9000, 4, 4)), ConsecutiveParams(about=1500))
    assert len(pairs) == 1499 and pairs[:2] == [(0, 6), (6, 12)]
    assert consecutive(list(range(100)), None, ConsecutiveParams(about=3)) == [(0, 33), (33, 66), (66, 99)]
    assert len(consecutive(list(range(10)), None, ConsecutiveParams(about=50))) == 9  # never below adjacent
    with pytest.raises(ConfigError, match="about"):
        ConsecutiveParams(about=10, stride=2)


def test_rre_has_no_floor_on_kittis_nearly_orthonormal_ground_truth(shared_kitti):
    """KITTI's official relative poses are rotations only to ~1e-6 (printed digits); arccos of the trace gave a
    perfect estimate 0.05 deg of RRE, larger than the paper's precision. The angle has no such floor now, and it
    is still the published arccos formula on exact rotations."""
    import warnings

    from regbench.datasets.kitti import KittiDataset, KittiParams
    from regbench.errors import DataWarning
    from regbench.metrics.pose_error import rre_deg

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        poses = KittiDataset(KittiParams(sequences=("00",)), data_root=shared_kitti).poses("00")
    T = se3.inv(poses[0]) @ poses[1]
    assert se3.rigidity_error(T) > 1e-7  # the data's own rounding
    trace = np.trace(T[:3, :3].T @ T[:3, :3])
    assert np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1))) > 0.04  # what the formula alone gives
    assert rre_deg(T[:3, :3], T[:3, :3]) < 1e-4
    rng = np.random.default_rng(0)
    for angle in (1e-3, 0.5, 30.0, 179.0):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        from scipy.spatial.transform import Rotation

        R = Rotation.from_rotvec(np.radians(angle) * axis).as_matrix()
        R0 = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        assert rre_deg(R0 @ R, R0) == pytest.approx(angle, rel=1e-6, abs=1e-9)
        exact = np.degrees(np.arccos(np.clip((np.trace((R0 @ R).T @ R0) - 1) / 2, -1, 1)))
        assert rre_deg(R0 @ R, R0) == pytest.approx(exact, abs=1e-5)
