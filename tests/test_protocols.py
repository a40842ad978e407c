"""Pair protocols: the 10 m walk on hand-made pose sequences, camera vs LiDAR positions, partial downloads,
exclusions, split overrides, pair-list files, and the real 10 m protocol over KITTI 08-10 (poses only)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from regbench import se3
from regbench.datasets import kitti, pairlist
from regbench.datasets.pairlist import PairEntry
from regbench.datasets.protocols import ConsecutiveParams, DistanceParams, consecutive, distance
from regbench.errors import ConfigError, DataError, DataWarning, UnknownNameError
from regbench.split import Split

from .conftest import TR, write_kitti


def _along_x(xs) -> tuple[list[int], np.ndarray]:
    poses = np.stack([se3.make_T(t=[x, 0.0, 0.0]) for x in xs])
    return list(range(len(xs))), poses


@pytest.mark.parametrize("xs, expected", [
    # 1 m per frame: the first frame beyond 10 m of 0 is 11 -> step back to 10; continue from 11, ...
    (np.arange(41.0), [(0, 10), (11, 21), (22, 32)]),
    # exactly 10 m is not "more than" 10 m: the pair ends one frame later than a >= test would end it
    (np.arange(0, 30.0, 2.5), [(0, 4), (5, 9)]),
    # 100 slow frames (0.05 m) then 1 m per frame: from frames 0-5 the first frame beyond 10 m lies outside the
    # 100-frame window, so they are skipped one by one; from frame 6, frame 105 (11 m) is inside it
    (np.r_[np.arange(0, 5.0, 0.05), 5 + np.arange(1, 30) * 1.0], [(6, 104), (105, 115), (116, 126)]),
    # faster than 10 m per frame: the step back lands on the frame itself, and the reference records (i, i)
    (np.array([0.0, 11.0, 22.0]), [(0, 0), (1, 1)]),
    # never 10 m away: no pairs
    (np.arange(0, 9.0, 0.5), []),
])
def test_distance_walk_on_hand_made_sequences(xs, expected):
    frames, poses = _along_x(xs)
    assert distance(frames, poses, DistanceParams()) == expected


def test_distance_walk_is_the_reference_loop():
    """An independent transcription of FCGF's KITTINMPairDataset loop over a random 3-D track."""
    rng = np.random.default_rng(3)
    steps = rng.uniform(0.0, 1.6, (400, 3)) * [1, 0.4, 0.05]
    frames, poses = _along_x(np.zeros(400))
    poses[:, :3, 3] = np.cumsum(steps, axis=0)
    ts = poses[:, :3, 3]
    valid = np.sqrt(((ts[None] - ts[:, None]) ** 2).sum(-1)) > 10
    files, curr, inames = [], 0, list(range(400))
    while curr in inames:
        nxt = np.where(valid[curr][curr:curr + 100])[0]
        if len(nxt) == 0:
            curr += 1
            continue
        nxt = nxt[0] + curr - 1
        if nxt in inames:
            files.append((curr, int(nxt)))
            curr = nxt + 1
    assert distance(frames, poses, DistanceParams()) == files
    assert distance(frames, poses, DistanceParams(window=5)) != files  # the window matters


def test_distance_walk_measures_the_given_positions():
    frames, poses = _along_x(np.arange(30.0))
    positions = poses[:, :3, 3] * 0.5  # half the distance: pairs twice as long
    assert distance(frames, poses, DistanceParams(), positions=positions)[0] == (0, 20)


def test_consecutive_stride_every_and_range():
    frames = [0, 1, 2, 3, 5, 6, 7]
    assert consecutive(frames, None, ConsecutiveParams()) == [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6)]
    assert consecutive(frames, None, ConsecutiveParams(stride=2, every=2)) == [(0, 2), (4, 6)]
    assert consecutive(frames, None, ConsecutiveParams(start=1, stop=4)) == [(1, 2), (2, 3)]


def _kitti_split(tmp_path, body: str):
    path = tmp_path / "s.toml"
    path.write_text('description = "t"\n[dataset]\nname = "kitti"\nsequences = ["00"]\n' + body)
    return path


def test_kitti_walk_uses_camera_positions(tmp_path):
    """With a 2 m lever arm between the LiDAR and cam0 and a turning car, LiDAR and camera positions cross 10 m
    at different frames; the KITTI dataset must hand the walk the camera positions, as the reference does."""
    Tr = se3.make_T(TR[:3, :3], [0.0, -0.3, -2.0])  # lidar 2 m behind cam0
    cam = []
    for k in range(60):
        yaw = 0.08 * k
        cam.append(se3.make_T(se3.rot_y(yaw), [4 * np.sin(yaw) * 3, 0.0, 4 * (1 - np.cos(yaw)) * 3]))
    cam = np.stack(cam)
    root = tmp_path / "k"
    (root / "sequences" / "00" / "velodyne").mkdir(parents=True)
    (root / "poses").mkdir()
    kitti.write_poses(root / "poses" / "00.txt", cam)
    kitti.write_calib_tr(root / "sequences" / "00" / "calib.txt", Tr)
    for k in range(60):
        kitti.write_bin(root / "sequences" / "00" / "velodyne" / f"{k:06d}.bin", np.zeros((1, 3)), np.zeros(1))
    split = Split(str(_kitti_split(tmp_path, '[protocol]\nname = "distance"\n')), data_root=root)
    got = [(s.target_frame, s.source_frame) for s in split.pairs()]
    frames = list(range(60))
    lidar = se3.inv(Tr)[None] @ cam @ Tr[None]
    assert got == [(j, i) for i, j in distance(frames, cam, DistanceParams())]  # the later frame is the target
    assert got != [(j, i) for i, j in distance(frames, lidar, DistanceParams())]
    # and the ground truth is still the LiDAR-frame relative pose
    T = split.pairs()[0].T_gt
    i, j = got[0]
    np.testing.assert_allclose(T, se3.inv(Tr) @ se3.inv(cam[i]) @ cam[j] @ Tr, atol=1e-9)


def test_partial_download_pairs_only_where_both_scans_exist(tmp_path):
    root = tmp_path / "k"
    write_kitti(root, frames=8)
    (root / "sequences" / "00" / "velodyne" / "000003.bin").unlink()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        split = Split(str(_kitti_split(tmp_path, "")), data_root=root)
        pairs = [(s.target_frame, s.source_frame) for s in split.pairs()]
    assert pairs == [(0, 1), (1, 2), (4, 5), (5, 6), (6, 7)]
    assert sum(issubclass(w.category, DataWarning) for w in caught) == 1
    assert "1 of 8 posed frames have no scan" in str(caught[0].message)
    poses_only = Split(str(_kitti_split(tmp_path, "")), data_root=root, poses_only=True)
    assert len(poses_only.pairs()) == 7


def test_exclude_overrides_and_protocol_switch(tiny_kitti, tmp_path):
    root, _, _ = tiny_kitti
    path = _kitti_split(tmp_path, '[protocol]\nname = "consecutive"\nexclude = ["00/000001-000002"]\n')
    ids = [s.pair_id for s in Split(str(path), data_root=root).pairs()]
    assert "00/000001-000002" not in ids and len(ids) == 4
    assert len(Split(str(path), {"stride": "2"}, data_root=root).pairs()) == 4  # (0, 2) .. (3, 5)
    split = Split(str(path), {"protocol": "distance", "min_dist_m": "1.2"}, data_root=root)
    assert split.protocol_name == "distance" and split.protocol.exclude == ("00/000001-000002",)
    assert [(s.target_frame, s.source_frame) for s in split.pairs()] == [(2, 0)]  # 0.5 m per frame
    assert Split(str(path), {"gt_refine": "icp"}, data_root=root).gt.refine == "icp"
    assert Split(str(path), {"gt.icp_iterations": "5"}, data_root=root).gt.icp_iterations == 5
    assert Split(str(path), {"voxel_m": "0.5"}, data_root=root).scans.voxel_m == 0.5
    with pytest.raises(UnknownNameError, match="protocol 'distanse'"):
        Split(str(path), {"protocol": "distanse"}, data_root=root)
    with pytest.raises(UnknownNameError, match="unknown gt parameter 'refin'"):
        Split(str(path), {"gt.refin": "icp"}, data_root=root)
    with pytest.raises(ConfigError, match="refine"):
        Split(str(path), {"gt_refine": "magic"}, data_root=root)
    assert Split(str(path), data_root=root).resolved()["gt"]["refine"] == "none"


def test_pair_list_round_trip_and_as_a_protocol(tiny_kitti, tmp_path):
    root, split_path, _ = tiny_kitti
    split = Split(str(split_path), data_root=root)
    entries = split.entries()
    out = tmp_path / "frozen" / "tiny.pairs"
    assert pairlist.write(out, entries, ["split: tiny"]) == 5
    back = pairlist.read(out)
    assert [(e.seq, e.target, e.source, e.provenance) for e in back] == \
        [(e.seq, e.target, e.source, e.provenance) for e in entries]
    for a, b in zip(back, entries):
        assert np.array_equal(a.T, b.T)  # exact: repr round-trips float64
    # a split file names the list relative to itself
    (tmp_path / "frozen" / "from-list.toml").write_text(
        '[dataset]\nname = "kitti"\n[protocol]\nname = "pair-list"\npath = "tiny.pairs"\n')
    frozen = Split(str(tmp_path / "frozen" / "from-list.toml"), data_root=root)
    specs, original = frozen.pairs(), split.pairs()
    assert [s.pair_id for s in specs] == [s.pair_id for s in original]
    assert all(np.array_equal(a.T_gt, b.T_gt) for a, b in zip(specs, original))
    pair = frozen.load_pair(specs[0], np.random.default_rng(0))
    assert pair.gt_provenance == "official" and len(pair.source) > 0
    # the command line names it relative to the working directory
    via_cli = Split(str(split_path), {"protocol": "pair-list", "path": str(out)}, data_root=root)
    assert len(via_cli.pairs()) == 5


@pytest.mark.parametrize("text, needle", [
    ("", "is not a regbench pair list"),
    ("# regbench pair list v1\n00 0 1 1 0 0\n", "12 numbers . provenance, got 6 fields"),
    ("# regbench pair list v1\n00 0 x " + "1 0 0 0 0 1 0 0 0 0 1 0 official\n", "invalid literal"),
    ("# regbench pair list v1\n00 0 1 " + "2 0 0 0 0 1 0 0 0 0 1 0 official\n", "not rigid"),
])
def test_corrupt_pair_lists_are_clear_errors(tmp_path, text, needle):
    path = tmp_path / "bad.pairs"
    path.write_text(text)
    with pytest.raises(DataError, match=needle) as info:
        pairlist.read(path)
    assert str(path) in str(info.value)


def test_pair_list_rejects_sequence_names_with_spaces(tmp_path):
    with pytest.raises(DataError, match="whitespace"):
        pairlist.write(tmp_path / "x.pairs", [PairEntry("my seq", 0, 1, np.eye(4))])


def _poses_only_kitti(shared_kitti, tmp_path, seqs=("08", "09", "10")):
    """A KITTI root of the shared pose files (linked, not copied). The shared slice has calib.txt for sequence
    00 only; the walk reads cam0 positions alone, so 00's Tr stands in for the others."""
    root = tmp_path / "kitti-poses"
    (root / "poses").mkdir(parents=True)
    for seq in seqs:
        (root / "poses" / f"{seq}.txt").symlink_to(shared_kitti / "poses" / f"{seq}.txt")
        (root / "sequences" / seq).mkdir(parents=True)
        (root / "sequences" / seq / "calib.txt").symlink_to(shared_kitti / "sequences" / "00" / "calib.txt")
    return root


def test_kitti_10m_protocol_on_the_real_poses(shared_kitti, tmp_path):
    """The published counts: 1358 train (00-05), 180 validation (06-07), 555 test (08-10, after the removed
    pair). With LiDAR instead of camera positions sequence 10 would start with (0, 30), not (0, 29)."""
    root = _poses_only_kitti(shared_kitti, tmp_path, [f"{k:02d}" for k in range(11)])
    overrides = {"gt.refine": "none"}
    test = Split("kitti-10m", overrides, data_root=root, poses_only=True).pairs()
    assert len(test) == 555
    ids = {s.pair_id for s in test}
    assert "08/000058-000015" not in ids and "08/000014-000000" in ids and "08/000078-000059" in ids
    assert "10/000029-000000" in ids
    train = Split("kitti-10m", {**overrides, "sequences": "00,01,02,03,04,05"}, data_root=root, poses_only=True)
    val = Split("kitti-10m", {**overrides, "sequences": "06,07"}, data_root=root, poses_only=True)
    assert (len(train.pairs()), len(val.pairs())) == (1358, 180)
    # every pair's camera positions are at most 10 m apart, and the next frame would be more than 10 m
    P = kitti.read_poses(shared_kitti / "poses" / "10.txt")
    for s in (s for s in test if s.seq == "10"):
        i, j = s.source_frame, s.target_frame
        assert np.linalg.norm(P[j, :3, 3] - P[i, :3, 3]) <= 10 < np.linalg.norm(P[j + 1, :3, 3] - P[i, :3, 3])
