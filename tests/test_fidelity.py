"""The published protocols, checked against published data: the KITTI 10 m pairs against GeoTransformer's own
metadata (../shared/data/kitti/reference), the ICP-refined ground truth against the shared reference."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from regbench import se3
from regbench.datasets.split import Split


def _poses_only_root(shared_kitti: Path, tmp_path: Path, seqs=("08", "09", "10")) -> Path:
    """Poses of ``seqs`` with sequence 00's calibration (the only one shared): the walk needs poses alone."""
    root = tmp_path / "kitti-poses"
    (root / "poses").mkdir(parents=True)
    for seq in seqs:
        (root / "poses" / f"{seq}.txt").symlink_to(shared_kitti / "poses" / f"{seq}.txt")
        (root / "sequences" / seq).mkdir(parents=True)
        (root / "sequences" / seq / "calib.txt").symlink_to(shared_kitti / "sequences" / "00" / "calib.txt")
    return root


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
    root = _poses_only_root(shared_kitti, tmp_path)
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
        grid = [[re.sub(r"\*\*|</?u>", "", cell) for cell in row] for row in _grid(table, "md")]
        accuracy = [k for k, c in enumerate(spec.columns) if c.better == "lower"]
        k = accuracy[-1]
        real, moved = k, len(spec.columns) + k
        assert [row[real] for row in grid] == ["1.23", "1.24", "2.00"], spec.name
        assert [row[moved] for row in grid] == ["1.235", "1.238", "2.000"], spec.name
        marks = table.values[(table.values["column"] == spec.columns[k].key)].set_index(["method", "split"])["mark"]
        assert marks[("a", "real")] == "best" and marks[("a", "moved")] == "best"
