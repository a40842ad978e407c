"""The realism battery (``regbench analyze realism``): each statistic against an independent computation on a
hand-made cloud, and the command end to end on a tiny simulated sequence compared with itself."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from click.testing import CliRunner

from regbench.analysis import realism as R
from regbench.cli import main


def _grid(step: float, half: float, z: float) -> np.ndarray:
    g = np.arange(-half, half + 1e-9, step)
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.c_[X.ravel(), Y.ravel(), np.full(X.size, z)]


def test_distances_against_their_formulas() -> None:
    p, q = np.array([1.0, 2.0, 1.0, 0.0]), np.array([0.0, 1.0, 2.0, 1.0])
    P, Q = p / p.sum(), q / q.sum()
    M = (P + Q) / 2
    kl = lambda a, b: sum(x * np.log2(x / y) for x, y in zip(a, b) if x > 0)  # noqa: E731
    assert R.js_distance(p, q) == pytest.approx(np.sqrt((kl(P, M) + kl(Q, M)) / 2))
    assert R.js_distance(p, p) == pytest.approx(0.0, abs=1e-9)
    assert R.js_distance([1, 0], [0, 1]) == pytest.approx(1.0)  # disjoint histograms: the maximum
    a = np.random.default_rng(0).normal(size=500)
    assert R.w1_distance(a, a + 0.3) == pytest.approx(0.3)  # a shift moves every unit of mass by the shift


def test_ground_fraction_and_roughness_on_a_plane_and_a_wall() -> None:
    ground = _grid(0.25, 20.0, -1.73)
    wall = np.c_[np.full(800, 8.0), np.linspace(-10, 10, 800), np.tile(np.linspace(-1.0, 3.0, 8), 100)]
    points = np.concatenate([ground, wall])
    mask = R.ground_mask(points)
    assert mask[:len(ground)].all() and not mask[len(ground):][wall[:, 2] > -1.5].any()
    # a checkerboard of +-1 cm on the plane: every 2 m cell's least-squares plane is z = -1.73, its RMS 1 cm
    bumpy = ground.copy()
    ij = np.round(bumpy[:, :2] / 0.25).astype(int)
    bumpy[:, 2] += 0.01 * np.where((ij.sum(1) % 2) == 0, 1.0, -1.0)
    rough = R.ground_roughness(bumpy)
    assert len(rough) > 50 and np.median(rough) == pytest.approx(0.01, rel=0.05)
    assert np.median(R.ground_roughness(ground)) == pytest.approx(0.0, abs=1e-9)


def test_eigen_features_match_numpy_on_a_line_a_plane_and_a_blob() -> None:
    rng = np.random.default_rng(1)
    line = np.c_[np.linspace(0, 10, 400), np.zeros(400), np.zeros(400)]
    plane = _grid(0.1, 2.0, 0.0)
    blob = rng.normal(scale=0.3, size=(3000, 3))
    for cloud, column in ((line, 0), (plane, 1), (blob, 2)):
        f = R.eigen_features(cloud, np.random.default_rng(0), sample=200)
        assert np.median(np.argmax(f, axis=1) == column) == 1, column
    # one query point, by hand: the 32 nearest within 1 m, numpy's covariance and eigenvalues
    f = R.eigen_features(blob, np.random.default_rng(0), sample=len(blob))
    from scipy.spatial import cKDTree

    d, nbr = cKDTree(blob).query(blob[0], k=32, distance_upper_bound=1.0)
    lam = np.sort(np.linalg.eigvalsh(np.cov(blob[nbr[np.isfinite(d)]].T, bias=True)))[::-1]
    assert f[0] == pytest.approx([(lam[0] - lam[1]) / lam[0], (lam[1] - lam[2]) / lam[0], lam[2] / lam[0]], rel=1e-6)


def test_spacing_incidence_and_elevation_on_a_flat_ground() -> None:
    ground = _grid(0.1, 6.0, -1.73)
    assert np.allclose(R.nn_spacing(ground), 0.1)
    far = ground[np.hypot(ground[:, 0], ground[:, 1]) > 2.0]
    got = R.incidence_deg(far, voxel=0.0)
    want = np.degrees(np.arccos(1.73 / np.linalg.norm(far, axis=1)))  # the angle between the ray and the vertical
    assert np.allclose(got, want, atol=0.01)
    assert np.allclose(R.elevations_deg(far), -np.degrees(np.arctan2(1.73, np.hypot(far[:, 0], far[:, 1]))))


def test_lowe_ratio_by_brute_force() -> None:
    d = np.random.default_rng(2).normal(size=(60, 33))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    D = np.linalg.norm(d[:, None] - d[None], axis=2)
    np.fill_diagonal(D, np.inf)
    two = np.sort(D, axis=1)[:, :2]
    assert np.allclose(R.lowe_ratio(d), two[:, 0] / two[:, 1])


def test_pair_and_drive_statistics() -> None:
    T = np.eye(4)
    T[:3, 3] = [2.0, 1.0, 0.0]
    short = T.copy()
    short[:3, 3] *= 0.9  # stops 10 % short of the motion: -0.1
    assert R.along_motion(short, T) == pytest.approx(-0.1)
    sideways = T.copy()
    sideways[:3, 3] += [-1.0, 2.0, 0.0]  # an error across the motion is not along it
    assert R.along_motion(sideways, T) == pytest.approx(0.0, abs=1e-12)
    src = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 5, 0]])
    assert R.consistent(T, src, src + [2.0, 1.0, 0.0]).all() and not R.consistent(np.eye(4), src, src + 2.0).any()
    c = R.Consensus(matches=100, truth=40, identity=6)
    assert (c.identity_share, c.inlier_ratio) == (pytest.approx(0.15), pytest.approx(0.4))
    # 1 m a frame, turning 1 deg a frame
    a = np.radians(np.arange(20) * 1.0)
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    heading = a - np.radians(0.5)  # the chord between two poses points half way through the turn
    poses[:, :2, 3] = np.cumsum(np.c_[np.cos(heading), np.sin(heading)], axis=0)
    step, turn = R.drive_steps(poses)
    assert np.allclose(step, 1.0) and np.allclose(turn, 1.0)


def test_command_compares_a_split_with_its_own_scans(tmp_path) -> None:
    """Against its own cache (KITTI layout), the same scans: every per-scan distance is 0."""
    small = ["-s", "frames=12", "-s", "beams=16", "-s", "azimuth_step_deg=1.0", "-s", "dynamic=false"]
    out = tmp_path / "out"
    from regbench.recipe import Recipe

    split = Recipe(split="sim", split_overrides=dict(s.split("=") for s in small[1::2])).build_split()
    split.dataset.prepare()
    result = CliRunner().invoke(main, ["analyze", "realism", "--split", "sim", *small, "--against",
                                       str(split.dataset.root), "--scans", "2", "--pairs", "1", "--icp-pairs", "2",
                                       "--no-figures", "--out", str(out)], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    rows = {r["key"]: r for r in csv.DictReader((out / "realism.csv").open())}
    for key in ("points", "range", "elevation", "ground_fraction", "eigen", "spacing", "incidence", "lowe", "speed",
                "yaw_rate"):
        assert float(rows[key]["distance"]) == pytest.approx(0.0, abs=1e-9), key
    assert "| statistic |" in (out / "realism.md").read_text()


def test_command_bad_input_is_one_line(tmp_path) -> None:
    result = CliRunner().invoke(main, ["analyze", "realism", "--split", "sim", "--against", str(tmp_path),
                                       "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and "Traceback" not in result.output and "KITTI-layout" in result.output
