"""KITTI: the loader and official relative poses on the real shared scans, a registration run that lands on the
ICP-refined reference, the ICP ground-truth refinement (composition order, cache, provenance), the preprocessed
scan cache, data-root resolution, and clear errors for corrupt or missing files."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from regbench import files, se3
from regbench.core import Cloud
from regbench.datasets import kitti, pairlist, refine, scan_cache
from regbench.datasets.kitti import KittiDataset, KittiParams
from regbench.datasets.pairlist import PairEntry
from regbench.datasets.refine import GtParams, RefineCache
from regbench.datasets.scan_cache import ScanCache, ScanParams, load_prepared
from regbench.errors import ConfigError, DataError, DataWarning
from regbench.split import Split

from .conftest import structured_scene, write_kitti


def _reference(shared: Path) -> dict[tuple[int, int], np.ndarray]:
    out = {}
    for line in (shared / "reference" / "00_icp_refined_0-5.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            parts = line.split()
            out[(int(parts[0]), int(parts[1]))] = se3.from_3x4_row([float(v) for v in parts[2:14]])
    return out


def _shared_dataset(shared: Path) -> KittiDataset:
    return KittiDataset(KittiParams(sequences=("00",)), data_root=shared)


# ---------------------------------------------------------------- real scans (../shared/data/kitti)

def test_real_scans_load_with_one_warning_for_the_missing_frames(shared_kitti):
    ds = _shared_dataset(shared_kitti)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert ds.frame_ids("00") == [0, 1, 2, 3, 4, 5]
        ds.frame_ids("00"), ds.poses("00")
    assert [str(w.message) for w in caught if issubclass(w.category, DataWarning)] == \
        ["sequence 00: 4535 of 4541 posed frames have no scan; they are skipped"]
    cloud = ds.load("00", 0)
    assert cloud.points.dtype == np.float32 and 100_000 < len(cloud) < 140_000
    raw = np.fromfile(shared_kitti / "sequences" / "00" / "velodyne" / "000000.bin", dtype=np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(cloud.points, raw[:, :3])
    np.testing.assert_array_equal(cloud.attrs["intensity"], raw[:, 3])
    assert 0 <= cloud.attrs["intensity"].min() and cloud.attrs["intensity"].max() <= 1


def test_real_official_relative_poses(shared_kitti):
    """T_ij = inv(Tr) inv(P_i) P_j Tr from the raw files, and the known flaw: (0 -> 1) ~0.18 m too long."""
    values = np.loadtxt(shared_kitti / "poses" / "00.txt")[:6]
    P = [np.vstack([v.reshape(3, 4), [0, 0, 0, 1]]) for v in values]
    tr_line = (shared_kitti / "sequences" / "00" / "calib.txt").read_text().split("Tr:")[1].split()
    Tr = np.vstack([np.array(tr_line, dtype=float).reshape(3, 4), [0, 0, 0, 1]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        specs = Split("kitti", {"sequences": "00", "stop": "6"}, data_root=shared_kitti).pairs()
    assert [(s.target_frame, s.source_frame) for s in specs] == [(k, k + 1) for k in range(5)]
    for s in specs:
        i, j = s.target_frame, s.source_frame
        expected = np.linalg.inv(Tr) @ np.linalg.inv(P[i]) @ P[j] @ Tr
        # 1e-6: Tr and P_k are printed to ~10 digits, so inverting by transpose (se3.inv) and by np.linalg.inv
        # differ in the 7th digit
        np.testing.assert_allclose(s.T_gt, expected, atol=1e-6)
        assert s.gt_provenance == "official"
        assert np.linalg.norm(s.T_gt[:3, 3]) == pytest.approx(0.86, abs=0.005)  # constant 0.86 m per frame
    ref = _reference(shared_kitti)
    assert np.linalg.norm(specs[0].T_gt[:3, 3]) - np.linalg.norm(ref[(0, 1)][:3, 3]) == pytest.approx(0.18, abs=0.01)


def test_real_registration_lands_on_the_refined_reference(shared_kitti, tmp_path):
    from regbench.engine.runner import RunOptions, run
    from regbench.registry import methods
    from regbench.runs.store import matrices, read_run

    methods.get("icp-p2l")  # the methods module is in place
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        result = run(RunOptions.make(method="icp-p2l", split="kitti", split_overrides={"sequences": "00", "stop": "6"},
                                data_root=str(shared_kitti), out=tmp_path / "run", threads=2))
    meta, df = read_run(result.run_dir)
    assert meta["gt_provenance"] == "official" and (df["status"] == "ok").all() and len(df) == 5
    ref = _reference(shared_kitti)
    for pid, T_est, T_gt in zip(df["pair_id"], matrices(df, "est"), matrices(df, "gt")):
        i, j = (int(v) for v in pid.split("/")[1].split("-"))
        assert np.linalg.norm(T_est[:3, 3] - ref[(i, j)][:3, 3]) < 0.04, pid      # near the refined reference
        assert np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) > 0.1, pid               # far from the official pose


def test_real_icp_refinement_moves_the_official_pose_to_the_reference(shared_kitti, tmp_path):
    """The default recipe lands within 1 cm of the shared reference (which GICP, VGICP and point-to-plane ICP
    agree on); FCGF's recipe is another transform (benchmarks/bench_gt_refine.py measures both on all pairs)."""
    ds = _shared_dataset(shared_kitti)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        official = se3.inv(ds.poses("00")[0]) @ ds.poses("00")[1]
    cache = RefineCache(tmp_path / "gt", ScanCache(tmp_path / "scans"))
    entry = PairEntry("00", 0, 1, official)
    [refined] = refine.refine_entries(ds, [entry], GtParams(refine="icp"), cache=cache)
    target = _reference(shared_kitti)[(0, 1)]
    assert np.linalg.norm(official[:3, 3] - target[:3, 3]) > 0.15
    assert np.linalg.norm(refined.T[:3, 3] - target[:3, 3]) < 0.01
    assert refined.provenance.startswith("icp-refined (cached; open3d point-to-plane, voxels 0.5/0.25/0.1 m")
    assert refined.info["gt"]["converged"] and 0 < refined.info["gt"]["median_residual_m"] < 0.05
    [fcgf] = refine.refine_entries(ds, [entry], GtParams(refine="fcgf"), cache=cache)
    assert np.linalg.norm(fcgf.T[:3, 3] - target[:3, 3]) < 0.1 and not np.allclose(fcgf.T, refined.T, atol=1e-4)
    assert fcgf.provenance.startswith("icp-refined (cached; FCGF recipe: open3d point-to-point, 5 cm cells")


# ---------------------------------------------------------------- ICP refinement

def _moved_pair(rng, T_true):
    world = structured_scene(rng, 6000)
    return world, se3.apply(se3.inv(T_true), world)  # target = world; source seen from T_true


def test_icp_refinement_composes_the_correction_on_the_correct_side(tmp_path):
    """The official pose is off by a small rotation + shift. D @ T_init recovers the truth; FCGF's T_init @ D
    (kept in the ``fcgf`` recipe) is visibly wrong once T_init carries a real translation (here 8 m)."""
    rng = np.random.default_rng(0)
    T_true = se3.make_T(se3.rot_z(np.radians(4.0)), [8.0, 1.0, 0.1])
    target, source = _moved_pair(rng, T_true)
    delta = se3.make_T(se3.rot_z(np.radians(1.0)), [0.08, -0.05, 0.0])
    T_init = delta @ T_true
    T_ref, info = refine.icp_refine(source, target, T_init, GtParams(refine="icp"))
    assert np.linalg.norm(T_ref[:3, 3] - T_true[:3, 3]) < 0.01 and info["fitness"] > 0.9 and info["converged"]
    T_fcgf, _ = refine.fcgf_refine(source, target, T_init)
    correction = se3.inv(T_init) @ T_fcgf  # FCGF's D: T_fcgf = T_init @ D
    np.testing.assert_allclose(correction @ T_init, T_true, atol=0.05)  # D is the right correction ...
    assert np.linalg.norm(T_fcgf[:3, 3] - T_true[:3, 3]) > 0.1  # ... composed on the wrong side


def test_fcgf_recipe_is_fcgfs():
    """5 cm cells of (xyz - min) / 0.05 (one point each), FCGF's fixed calibration for the initial pose."""
    points = np.array([[0.0, 0, 0], [0.04, 0.01, 0.0], [0.06, 0, 0], [0.0, 0.049, 0.0], [0.0, 0.051, 0.0]])
    np.testing.assert_array_equal(refine.fcgf_cells(points), points[[0, 2, 4]])
    assert (refine.FCGF_QUANTIZATION_M, refine.FCGF_MAX_DIST_M, refine.FCGF_ITERATIONS) == (0.05, 0.2, 200)
    assert se3.rigidity_error(refine.FCGF_VELO2CAM) < 1e-5
    Tr = se3.make_T(se3.rot_z(0.3), [0.1, 0.2, 0.3])
    cam = se3.make_T(se3.rot_y(0.1), [0.0, 0.0, 10.0])  # camera-frame relative pose, inv(P_t) P_s
    T = se3.inv(Tr) @ cam @ Tr
    M = refine.fcgf_initial(T, Tr)
    np.testing.assert_allclose(M, se3.inv(refine.FCGF_VELO2CAM) @ cam @ refine.FCGF_VELO2CAM, atol=1e-12)
    np.testing.assert_array_equal(refine.fcgf_initial(T, None), T)


class _ArrayDataset:
    """A minimal dataset over in-memory scans written to files (for the cache keys)."""

    name = "arrays"
    scan_reader = "arrays-npy"

    def __init__(self, folder: Path, scans: dict[int, np.ndarray]):
        self.folder, self.loads = folder, 0
        for k, pts in scans.items():
            np.save(folder / f"{k}.npy", pts)

    def scan_path(self, seq, frame):
        return self.folder / f"{frame}.npy"

    def load(self, seq, frame):
        self.loads += 1
        return Cloud(np.load(self.scan_path(seq, frame)))


def test_refinement_is_cached_with_its_provenance(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    T_true = se3.make_T(se3.rot_z(0.02), [2.0, 0.3, 0.0])
    target, source = _moved_pair(rng, T_true)
    ds = _ArrayDataset(tmp_path, {0: target, 1: source})
    entry = PairEntry("s", 0, 1, se3.make_T(se3.rot_z(0.03), [2.1, 0.25, 0.0]), "official")
    cache = RefineCache(tmp_path / "gt", ScanCache(tmp_path / "scans"))
    p = GtParams(refine="icp")
    [first] = refine.refine_entries(ds, [entry], p, cache=cache)
    assert ds.loads == 2 and np.linalg.norm(first.T[:3, 3] - T_true[:3, 3]) < 0.05
    assert first.provenance == ("icp-refined (cached; open3d point-to-plane, voxels 0.5/0.25/0.1 m, max_dist "
                                "1.5/0.6/0.25 m, 100 iterations per level; init official)")
    assert first.info["gt"]["refine"] == "icp" and first.info["gt"]["converged"] is True
    monkeypatch.setattr(refine, "icp_refine", lambda *a: pytest.fail("refined twice"))
    [again] = refine.refine_entries(ds, [entry], p, cache=cache)
    assert ds.loads == 2 and np.array_equal(again.T, first.T) and again.provenance == first.provenance
    assert again.info == first.info  # the recipe's facts come back from the cache
    [kept] = refine.refine_entries(ds, [first], p, cache=cache)  # already refined: left alone
    assert kept is first
    monkeypatch.undo()
    [other] = refine.refine_entries(ds, [entry], GtParams(refine="icp", icp_iterations=1), cache=cache)
    assert "1 iterations per level" in other.provenance and not np.array_equal(other.T, first.T)
    [fcgf] = refine.refine_entries(ds, [entry], GtParams(refine="fcgf"), cache=cache)
    assert "FCGF recipe" in fcgf.provenance and ds.loads == 6  # other recipes: other entries
    [fcgf_again] = refine.refine_entries(ds, [entry], GtParams(refine="fcgf", icp_iterations=7), cache=cache)
    assert ds.loads == 6 and np.array_equal(fcgf_again.T, fcgf.T)  # icp_* do not apply to the fcgf recipe


def test_split_refines_with_the_limit_applied_first(tiny_kitti, tmp_path):
    root, split_path, _ = tiny_kitti
    split = Split(str(split_path), {"gt_refine": "icp"}, data_root=root)
    specs = split.pairs(limit=2)
    assert len(specs) == 2 and all(s.gt_provenance.startswith("icp-refined (cached;") for s in specs)
    assert split.gt_provenance == specs[0].gt_provenance
    assert split.load_pair(specs[0], np.random.default_rng(0)).gt_provenance == specs[0].gt_provenance


# ---------------------------------------------------------------- preprocessed-scan cache

def test_scan_cache_reads_no_raw_scan_the_second_time(tiny_kitti, tmp_path, monkeypatch):
    root, _, _ = tiny_kitti
    ds = KittiDataset(KittiParams(sequences=("00",)), data_root=root)
    params = ScanParams(voxel_m=0.5)
    cache = ScanCache(tmp_path / "cache")
    cold = load_prepared(ds, "00", 1, params, cache)
    assert len(cold) < 4000 - 1 and "intensity" in cold.attrs
    reads = []
    real_read = kitti.read_bin
    monkeypatch.setattr(kitti, "read_bin", lambda *a, **k: reads.append(a) or real_read(*a, **k))
    real_open = open

    def watched_open(path, *args, **kwargs):
        if str(path).endswith(".bin"):
            reads.append(path)
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr("builtins.open", watched_open)
    warm = load_prepared(ds, "00", 1, params, cache)
    assert reads == []
    np.testing.assert_array_equal(warm.points, cold.points)
    np.testing.assert_array_equal(warm.attrs["intensity"], cold.attrs["intensity"])
    monkeypatch.undo()
    # other parameters, or other content, are other entries
    assert len(load_prepared(ds, "00", 1, ScanParams(voxel_m=1.0), cache)) < len(cold)
    scan = root / "sequences" / "00" / "velodyne" / "000001.bin"
    kitti.write_bin(scan, np.zeros((10, 3)), np.zeros(10))
    assert len(load_prepared(ds, "00", 1, params, cache)) == 1


def test_scan_cache_is_keyed_by_content_not_by_path(tiny_kitti, tmp_path):
    root, _, _ = tiny_kitti
    cache = ScanCache(tmp_path / "cache")
    params = ScanParams(voxel_m=0.5)
    a = root / "sequences" / "00" / "velodyne" / "000001.bin"
    b = tmp_path / "copy.bin"
    b.write_bytes(a.read_bytes())
    assert cache.key(a, "kitti-bin4", params) == cache.key(b, "kitti-bin4", params)
    assert cache.key(a, "kitti-bin4", params) != cache.key(a, "boreas-bin6", params)
    assert cache.key(a, "kitti-bin4", params) == cache.key(a, "kitti-bin4", ScanParams(voxel_m=0.5, cache=False))


class _RingDataset(_ArrayDataset):
    """Scans with the attributes a Boreas scan carries (intensity, ring, time)."""

    def load(self, seq, frame):
        cloud = super().load(seq, frame)
        n = len(cloud)
        return Cloud(cloud.points, {"intensity": np.linspace(0, 1, n, dtype=np.float32),
                                    "ring": (np.arange(n) % 128).astype(np.float32),
                                    "time": np.linspace(0, 0.1, n, dtype=np.float32)})


def test_a_cache_hit_gives_back_every_attribute_the_miss_gave(tmp_path):
    """A crop-only preparation keeps ring and time; the cached entry must keep them too, or the second run's
    beam dropout (which reads ``ring``) differs from the first's."""
    rng = np.random.default_rng(4)
    ds = _RingDataset(tmp_path, {0: structured_scene(rng, 3000)})
    cache = ScanCache(tmp_path / "cache")
    params = ScanParams(crop_range_m=20.0)
    cold = load_prepared(ds, "s", 0, params, cache)
    warm = load_prepared(ds, "s", 0, params, cache)
    assert ds.loads == 1  # the second came from the cache
    assert set(cold.attrs) == {"intensity", "ring", "time"}
    assert set(warm.attrs) == set(cold.attrs)
    for name in cold.attrs:
        np.testing.assert_array_equal(warm.attrs[name], cold.attrs[name])
        assert warm.attrs[name].dtype == cold.attrs[name].dtype
    np.testing.assert_array_equal(warm.points, cold.points)


def test_an_interrupted_cache_write_is_never_read(tiny_kitti, tmp_path, monkeypatch):
    root, _, _ = tiny_kitti
    ds = KittiDataset(KittiParams(sequences=("00",)), data_root=root)
    cache = ScanCache(tmp_path / "cache")
    params = ScanParams(voxel_m=0.5)
    real_replace = os.replace

    def crash(src, dst):  # the process dies after writing the temporary, before renaming it
        if str(dst).endswith(".npz"):
            raise KeyboardInterrupt
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        load_prepared(ds, "00", 2, params, cache)
    monkeypatch.undo()
    entry = cache._entry(cache.key(ds.scan_path("00", 2), ds.scan_reader, params))
    assert not entry.exists()
    # a half-written entry (a torn write outside our control) is detected and rebuilt
    entry.parent.mkdir(parents=True, exist_ok=True)
    good = scan_cache.preprocess(ds.load("00", 2), params)
    entry.write_bytes(b"PK\x03\x04 torn")
    again = load_prepared(ds, "00", 2, params, cache)
    np.testing.assert_array_equal(again.points, good.points)
    assert ScanCache._load(entry) is not None


def test_a_missing_scan_is_the_same_clear_error_through_the_cache(tiny_kitti, tmp_path):
    """A pair list frozen on a complete download (``--poses-only``) run on a partial one: the missing scan must be
    a one-line DataError whether it is met raw, through the scan cache or by the ICP refinement's cache key."""
    root, split_path, _ = tiny_kitti
    frozen = tmp_path / "frozen.pairs"
    pairlist.write(frozen, Split(str(split_path), data_root=root).entries())
    (root / "sequences" / "00" / "velodyne" / "000002.bin").unlink()
    listed = {"protocol": "pair-list", "path": str(frozen)}
    for extra in ({}, {"voxel_m": "0.5"}):
        split = Split(str(split_path), {**listed, **extra}, data_root=root)
        with pytest.raises(DataError, match="scan file not found: .*000002.bin"):
            for spec in split.pairs():
                split.load_pair(spec, np.random.default_rng(0))
    with pytest.raises(DataError, match="scan file not found: .*000002.bin"):
        Split(str(split_path), {**listed, "gt_refine": "icp"}, data_root=root).pairs()


def test_split_scans_section_prepares_and_caches(tiny_kitti):
    root, split_path, _ = tiny_kitti
    split = Split(str(split_path), {"voxel_m": "0.5", "crop_range_m": "20"}, data_root=root)
    pair = split.load_pair(split.pairs()[0], np.random.default_rng(0))
    assert len(pair.source) < 3000 and np.linalg.norm(pair.source.points, axis=1).max() <= 20 + 0.5
    assert split.resolved()["scans"] == {"voxel_m": 0.5, "crop_range_m": 20.0, "cache": True}


# ---------------------------------------------------------------- roots and bad input

def test_data_root_precedence(tiny_kitti, tmp_path, monkeypatch):
    root, _, _ = tiny_kitti
    other = tmp_path / "other"
    write_kitti(other, frames=3)
    config = tmp_path / "config.toml"
    config.write_text(f'[data_roots]\nkitti = "{other}"\n')
    monkeypatch.setenv("REGBENCH_CONFIG", str(config))
    monkeypatch.delenv("REGBENCH_KITTI_ROOT", raising=False)
    ds = KittiDataset(KittiParams(sequences=("00",)))
    assert ds.root == other and "config.toml" in ds.root_source and len(ds.frame_ids("00")) == 3
    monkeypatch.setenv("REGBENCH_KITTI_ROOT", str(root))
    assert KittiDataset(KittiParams(sequences=("00",))).root == root
    assert KittiDataset(KittiParams(sequences=("00",)), data_root=other).root == other
    monkeypatch.delenv("REGBENCH_KITTI_ROOT")
    config.unlink()
    with pytest.raises(DataError) as info:
        KittiDataset(KittiParams())
    message = str(info.value)
    assert "--data-root" in message and "REGBENCH_KITTI_ROOT" in message and "[data_roots] kitti" in message
    assert "sequences/XX/velodyne/NNNNNN.bin" in message


@pytest.mark.parametrize("text, needle", [
    ('[data_root]\nkitti = "/x"\n', "unknown key 'data_root'. Did you mean 'data_roots'"),
    ('[data_roots\nkitti = "/x"\n', "is not valid TOML"),
    (b'[data_roots]\nkitti = "\xff"\n', "is not UTF-8 text"),
])
def test_a_bad_user_config_is_one_line_naming_it(tmp_path, monkeypatch, text, needle):
    """The user config is read and checked as split and sweep files are (toml_files)."""
    config = tmp_path / "config.toml"
    config.write_bytes(text if isinstance(text, bytes) else text.encode())
    monkeypatch.setenv("REGBENCH_CONFIG", str(config))
    monkeypatch.delenv("REGBENCH_KITTI_ROOT", raising=False)
    with pytest.raises(ConfigError) as info:
        KittiDataset(KittiParams())
    assert needle in str(info.value) and str(config) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("damage, needle", [
    (lambda r: (r / "poses" / "00.txt").unlink(), "pose file not found"),
    (lambda r: (r / "poses" / "00.txt").write_text("1 2 3\n"), "3 numbers per line, expected 12"),
    (lambda r: (r / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 zero\n"), "corrupt pose file"),
    (lambda r: (r / "poses" / "00.txt").write_text(""), "is empty"),
    (lambda r: (r / "sequences" / "00" / "calib.txt").unlink(), "calibration file not found"),
    (lambda r: (r / "sequences" / "00" / "calib.txt").write_text("P0: 1 2 3\n"), "no valid 'Tr:' line"),
    (lambda r: (r / "sequences" / "00" / "calib.txt").write_bytes(b"\xff\xfe\x00"), "not text"),
    (lambda r: [p.unlink() for p in (r / "sequences" / "00" / "velodyne").glob("*.bin")], "no scans with poses"),
])
def test_corrupt_and_missing_files_are_one_line_errors(tiny_kitti, damage, needle):
    root, split_path, _ = tiny_kitti
    damage(root)
    with pytest.raises(DataError, match=needle) as info:
        Split(str(split_path), data_root=root).pairs()
    assert "Traceback" not in str(info.value) and len(str(info.value).splitlines()[0]) < 300


def test_missing_velodyne_folder_shows_the_layout(tiny_kitti):
    root, split_path, _ = tiny_kitti
    for p in (root / "sequences" / "00" / "velodyne").glob("*.bin"):
        p.unlink()
    (root / "sequences" / "00" / "velodyne").rmdir()
    with pytest.raises(DataError, match="missing folder .*velodyne") as info:
        Split(str(split_path), data_root=root).pairs()
    assert "ROOT/poses/XX.txt" in str(info.value)
    assert len(Split(str(split_path), data_root=root, poses_only=True).pairs()) == 5  # poses alone still work
