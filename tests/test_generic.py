"""The generic folder: .bin / .ply / .pcd scans with KITTI or TUM poses, or a pair list; clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench import se3
from regbench.datasets import kitti, pairlist
from regbench.datasets.generic import GenericDataset, GenericParams, read_point_file, write_tum
from regbench.datasets.pairlist import PairEntry
from regbench.errors import DataError
from regbench.split import Split

from .conftest import structured_scene


def _write_cloud(path: Path, points: np.ndarray, intensity: np.ndarray) -> None:
    if path.suffix == ".bin":
        kitti.write_bin(path, points, intensity)
        return
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(points.astype(np.float32))
    pcd.point.intensity = o3d.core.Tensor(intensity.astype(np.float32).reshape(-1, 1))
    assert o3d.t.io.write_point_cloud(str(path), pcd)


def write_generic(folder: Path, names: list[str], poses: str = "kitti") -> np.ndarray:
    """Scans of one scene from len(names) poses; ``poses`` is 'kitti', 'tum' or 'none'."""
    rng = np.random.default_rng(0)
    world = structured_scene(rng, 3000).astype(np.float64)
    W = np.stack([se3.make_T(se3.rot_z(0.02 * k), [0.7 * k, 0.05 * k, 0.0]) for k in range(len(names))])
    (folder / "scans").mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        local = se3.apply(se3.inv(W[k]), world[k:])
        _write_cloud(folder / "scans" / name, local, rng.uniform(0, 1, len(local)))
    if poses == "kitti":
        kitti.write_poses(folder / "poses.txt", W)
    elif poses == "tum":
        write_tum(folder / "poses_tum.txt", np.array([float(Path(n).stem) for n in names]), W)
    return W


def _split(tmp_path: Path, protocol: str = "consecutive", extra: str = "") -> str:
    path = tmp_path / "g.toml"
    path.write_text(f'[dataset]\nname = "generic"\n{extra}\n[protocol]\nname = "{protocol}"\n')
    return str(path)


def _check_alignment(split: Split, shift: int = 1) -> None:
    for spec in split.pairs():
        pair = split.load_pair(spec, np.random.default_rng(0))
        moved = se3.apply(spec.T_gt, pair.source.points.astype(np.float64))
        n = spec.source_frame - spec.target_frame
        np.testing.assert_allclose(moved, pair.target.points[n * shift:], atol=1e-3)


def test_mixed_formats_with_kitti_poses(tmp_path):
    root = tmp_path / "data"
    W = write_generic(root / "drive", ["000000.bin", "000001.ply", "000002.pcd", "000003.bin"])
    split = Split(_split(tmp_path), data_root=root)
    assert split.dataset.sequences() == ["drive"]
    specs = split.pairs()
    assert [s.pair_id for s in specs] == [f"drive/{k:06d}-{k + 1:06d}" for k in range(3)]
    np.testing.assert_allclose(specs[1].T_gt, se3.inv(W[1]) @ W[2], atol=1e-9)
    _check_alignment(split)
    for k in range(4):
        assert "intensity" in split.dataset.load("drive", k).attrs


def test_tum_poses_matched_by_timestamp(tmp_path):
    root = tmp_path / "data"
    names = ["1000.00.pcd", "1000.10.pcd", "1000.20.pcd"]
    W = write_generic(root, names, poses="tum")
    split = Split(_split(tmp_path), data_root=root)
    assert split.dataset.sequences() == ["."]
    specs = split.pairs()
    assert [(s.target_frame, s.source_frame) for s in specs] == [(0, 1), (1, 2)]
    np.testing.assert_allclose(specs[0].T_gt, se3.inv(W[0]) @ W[1], atol=1e-6)  # TUM stores 9 decimals
    _check_alignment(split)


def test_pair_list_instead_of_poses(tmp_path):
    root = tmp_path / "data"
    W = write_generic(root / "seqA", ["a.ply", "b.ply", "c.ply"], poses="none")
    pairlist.write(root / "seqA" / "pairs.txt", [PairEntry("x", 0, 2, se3.inv(W[0]) @ W[2], "hand-measured")])
    split = Split(_split(tmp_path, "listed"), data_root=root)
    [spec] = split.pairs()
    assert (spec.seq, spec.target_frame, spec.source_frame, spec.gt_provenance) == ("seqA", 0, 2, "hand-measured")
    _check_alignment(split)
    with pytest.raises(DataError, match="its pairs can only come from pairs.txt"):
        Split(_split(tmp_path), data_root=root).pairs()


def test_pair_list_frames_are_the_scan_numbers_with_or_without_poses(tmp_path):
    """Numbered scans that do not start at 0: a pairs.txt frame is the scan's own number, as it is with a
    poses.txt beside it (not its position in the sorted listing, which would pick other scans silently)."""
    root = tmp_path / "data"
    names = ["000001.bin", "000002.bin", "000003.bin"]
    W = write_generic(root / "seqA", names, poses="none")  # file k of the list was seen from W[k]
    pairlist.write(root / "seqA" / "pairs.txt", [PairEntry("x", 1, 2, se3.inv(W[0]) @ W[1], "hand"),
                                                 PairEntry("x", 1, 3, se3.inv(W[0]) @ W[2], "hand")])
    split = Split(_split(tmp_path, "listed"), data_root=root)
    assert [s.pair_id for s in split.pairs()] == ["seqA/000001-000002", "seqA/000001-000003"]
    assert split.dataset.scan_path("seqA", 3).name == "000003.bin"
    _check_alignment(split)
    # the same folder with poses gives the same frames
    kitti.write_poses(root / "seqA" / "poses.txt", np.concatenate([np.eye(4)[None], W]))
    with_poses = Split(_split(tmp_path, "listed"), data_root=root)
    assert with_poses.dataset.scan_path("seqA", 3).name == "000003.bin"
    _check_alignment(with_poses)


@pytest.mark.parametrize("setup, needle", [
    (lambda r: (r / "s" / "poses_tum.txt").write_text("1 0 0 0 0 0 0 1\n"), "both poses.txt and poses_tum.txt"),
    (lambda r: (r / "s" / "poses.txt").write_text("1 2\n"), "corrupt pose file|2 numbers per line"),
    (lambda r: (r / "s" / "scans" / "000001.ply").write_bytes(b"ply\nformat nonsense\n"), "corrupt point cloud"),
    (lambda r: (r / "s" / "scans" / "000002.bin").write_bytes(b"\x00" * 10), "not a multiple of 16"),
])
def test_bad_input_is_a_clear_error(tmp_path, setup, needle):
    root = tmp_path / "data"
    write_generic(root / "s", ["000000.bin", "000001.ply", "000002.bin"])
    setup(root)
    split = Split(_split(tmp_path), data_root=root)
    with pytest.raises(DataError, match=needle):
        for spec in split.pairs():
            split.load_pair(spec, np.random.default_rng(0))


def test_missing_scans_folder_shows_the_layout(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no scans/ folder") as info:
        Split(_split(tmp_path), data_root=tmp_path / "empty").pairs()
    assert "poses_tum.txt" in str(info.value)
    with pytest.raises(DataError, match="missing folder"):
        Split(_split(tmp_path, extra='sequences = ["nope"]'), data_root=tmp_path / "empty").pairs()


def test_read_point_file_empty_ply_is_an_empty_cloud(tmp_path):
    path = tmp_path / "e.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                    "property float z\nend_header\n")
    assert len(read_point_file(path)) == 0
    assert GenericParams().bin_fields == 4
    assert GenericDataset.check(tmp_path).problems  # no scans/ anywhere


def test_timestamp_names_are_the_files_in_order(tmp_path):
    """Scans named by nanosecond timestamps, as recorders write them: the frames are the files present, in
    numeric order (not a frame table as long as the largest timestamp), with KITTI poses and with a pair list."""
    from click.testing import CliRunner

    from regbench.cli import main

    root = tmp_path / "data"
    stamps = [1616323565123456789, 1616323565223456789, 1616323565323456789]
    W = write_generic(root / "rec", [f"{t}.pcd" for t in stamps])  # file k seen from W[k]
    split = Split(_split(tmp_path), data_root=root)
    seq = split.dataset._seq("rec")
    assert seq.frames == [0, 1, 2] and len(seq.has_scan) == 3
    assert split.dataset.scan_path("rec", 2).name == f"{stamps[2]}.pcd"
    specs = split.pairs()
    assert [(s.target_frame, s.source_frame) for s in specs] == [(0, 1), (1, 2)]
    np.testing.assert_allclose(specs[1].T_gt, se3.inv(W[1]) @ W[2], atol=1e-9)
    _check_alignment(split)
    (root / "rec" / "poses.txt").unlink()
    pairlist.write(root / "rec" / "pairs.txt", [PairEntry("x", 0, 2, se3.inv(W[0]) @ W[2], "hand")])
    _check_alignment(Split(_split(tmp_path, "listed"), data_root=root))
    result = CliRunner().invoke(main, ["data", "check", "generic", "--data-root", str(root)])
    assert result.exit_code == 0, result.output
    assert "rec" in result.output and "pairs.txt: 1 pairs" in result.output
