"""SC2-PCR and MAC on synthetic correspondences with known inliers, their building blocks against independent
computations, the shared FPFH front end, and their configs."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import sparse
from scipy.spatial.transform import Rotation

from regbench import config as config_mod
from regbench.errors import ConfigError
from regbench.methods import consensus, mac, sc2pcr
from regbench.methods.fpfh import FpfhFeaturesConfig, fpfh_correspondences
from regbench.registry import methods
from regbench.se3 import apply, euler_zyx_to_R, make_T

T_TRUE = make_T(euler_zyx_to_R(*np.radians([120.0, 3.0, -2.0])), [6.0, -4.0, 0.5])


def correspondences(n: int, inlier_fraction: float, noise: float = 0.02, seed: int = 0):
    """(source, target, inlier mask): inliers follow T_TRUE (plus noise), outliers are uniform in the scene."""
    rng = np.random.default_rng(seed)
    scene = np.array([40.0, 40.0, 4.0])
    source = rng.uniform(-1, 1, (n, 3)) * scene
    target = apply(T_TRUE, source) + rng.normal(0, noise, (n, 3))
    inliers = np.zeros(n, dtype=bool)
    inliers[rng.permutation(n)[: int(round(n * inlier_fraction))]] = True
    target[~inliers] = rng.uniform(-1, 1, ((~inliers).sum(), 3)) * scene
    return source.astype(np.float32), target.astype(np.float32), inliers


@pytest.fixture(scope="module")
def ninety_percent_outliers():
    return correspondences(1500, 0.10)


@pytest.mark.parametrize("estimator, cfg", [(sc2pcr.sc2pcr, sc2pcr.Sc2PcrConfig()), (mac.mac, mac.MacConfig())])
def test_exact_recovery_with_ninety_percent_outliers(estimator, cfg, ninety_percent_outliers):
    source, target, inliers = ninety_percent_outliers
    T, info = estimator(source, target, cfg)
    # The same inliers as the ground truth's, and the least-squares fit to them.
    found = consensus.residuals(T[None], source, target)[0] < 0.6
    np.testing.assert_array_equal(found, inliers)
    np.testing.assert_allclose(T, T_TRUE, atol=0.01)
    assert info["inliers"] == inliers.sum()


@pytest.mark.parametrize("estimator, cfg", [(sc2pcr.sc2pcr, sc2pcr.Sc2PcrConfig()), (mac.mac, mac.MacConfig())])
def test_pure_outliers_give_no_consensus(estimator, cfg):
    source, target, _ = correspondences(800, 0.0)
    try:
        T, info = estimator(source, target, cfg)
    except ValueError:  # MAC may find no clique at all: a failed pair, which is right
        return
    assert info["inliers"] < 20  # whatever it returns explains almost nothing


def test_weighted_rigid_fit_matches_scipy():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2, 50, 3))
    R_true = Rotation.random(2, random_state=2)
    B = np.stack([R_true[i].apply(A[i]) + [1.0, -2.0, 3.0] for i in range(2)]) + rng.normal(0, 0.05, A.shape)
    w = rng.uniform(0.1, 1.0, (2, 50))
    T = consensus.weighted_rigid_fit(A, B, w)
    for i in range(2):  # independently: scipy's Kabsch on centred points with the same weights
        ca, cb = np.average(A[i], axis=0, weights=w[i]), np.average(B[i], axis=0, weights=w[i])
        R, _ = Rotation.align_vectors(B[i] - cb, A[i] - ca, weights=w[i])
        np.testing.assert_allclose(T[i, :3, :3], R.as_matrix(), atol=1e-5)
        np.testing.assert_allclose(T[i, :3, 3], cb - R.as_matrix() @ ca, atol=1e-4)
    assert np.linalg.det(T[0, :3, :3]) == pytest.approx(1.0)


def test_compatibility_graph_and_clustering_against_loops():
    source, target, _ = correspondences(60, 0.5, noise=0.05, seed=3)
    graph = mac.compatibility_graph(source, target, 0.6, 0.9).toarray()
    n = len(source)
    S = np.zeros((n, n))
    for i, j in itertools.permutations(range(n), 2):
        d = abs(np.linalg.norm(source[i] - source[j]) - np.linalg.norm(target[i] - target[j]))
        s = 1 - d**2 / 0.36
        S[i, j] = s if s >= 0.9 else 0.0
    np.testing.assert_allclose(graph, S * (S @ S), rtol=1e-4)  # float32 distances, as the authors'
    factors, mean, total = mac.clustering_factors(sparse.csr_matrix(graph))
    expected = np.zeros(n)
    for i in range(n):
        nb = np.flatnonzero(graph[i])
        tri = sum(np.cbrt(graph[i, a] * graph[i, b] * graph[a, b]) for a, b in itertools.combinations(nb, 2))
        expected[i] = tri / (len(nb) * (len(nb) - 1) / 2) if len(nb) > 1 else 0.0
    np.testing.assert_allclose(factors, expected, rtol=1e-9)
    assert mean == pytest.approx(expected.mean())
    assert np.all(np.diag(graph) == 0) and np.allclose(graph, graph.T)
    assert total > 0


def test_otsu_splits_two_modes():
    rng = np.random.default_rng(4)
    values = np.r_[rng.uniform(0, 1, 300), rng.uniform(9, 10, 100)]
    # MAC's threshold is the lower edge of the last bin of the lower class: within the first mode's top bin.
    assert 0.8 <= mac.otsu_threshold(values) < 9.0


def test_cliques_weights_and_node_guided_selection_against_brute_force():
    import igraph

    rng = np.random.default_rng(5)
    n = 14
    upper = np.triu(rng.integers(1, 5, (n, n)) * (rng.random((n, n)) < 0.6), 1).astype(float)
    graph = sparse.csr_matrix(upper + upper.T)
    cliques = igraph.Graph(n=n, edges=list(zip(*np.nonzero(upper)))).maximal_cliques(min=3)
    sizes, members = mac.maximal_cliques(graph, 3, 10_000)
    assert list(sizes) == [len(c) for c in cliques] and list(members) == [v for c in cliques for v in c]
    weight = [sum(graph[a, b] for a, b in itertools.combinations(c, 2)) for c in cliques]
    np.testing.assert_allclose(mac.clique_weights(sizes, members, graph), weight)
    expected = []
    for v in range(n):
        having = [k for k, c in enumerate(cliques) if v in c]
        if having:
            best = max(having, key=lambda k: (weight[k], -k))  # the greatest weight, the earliest among equals
            if best not in expected:
                expected.append(best)
    assert list(mac.node_guided_selection(sizes, members, np.array(weight))) == expected
    # The streamed pass (chunks of a few lines, so winners change between chunks) selects the same cliques.
    for chunk_bytes in (8, 40, 1 << 20):
        g_sizes, g_members, count = mac.guided_cliques(graph, 3, 10_000, chunk_bytes)
        assert count == len(cliques)
        assert [list(c) for c in np.split(g_members, np.cumsum(g_sizes)[:-1])] == [list(cliques[k]) for k in expected]
    with pytest.raises(ValueError, match="exceed max_cliques=2"):
        mac.maximal_cliques(graph, 3, 2)


def test_sc2pcr_seeds_are_local_maxima():
    source = np.array([[0, 0, 0], [0.1, 0, 0], [5, 0, 0], [5.2, 0, 0]], dtype=np.float32)
    near = sparse.csr_matrix(consensus.pairwise_distances(source, slice(0, 4)) < 0.6)
    seeds = sc2pcr._seeds(near, np.array([0.2, 0.9, 0.5, 0.4]), 2)
    assert list(seeds) == [1, 2]


# ---------------------------------------------------------------------------- the shared front end, configs

def _street(seed: int = 0):
    from .test_methods import SMALL_MOTION, make_pair

    return make_pair(SMALL_MOTION, seed), SMALL_MOTION


def test_the_three_fpfh_methods_share_one_front_end():
    (source, target), _ = _street()
    overrides = {"voxel_size": "0.5", "normal_radius": "1.0", "feature_radius": "2.5", "max_keypoints": "1500"}
    configs = [config_mod.build(methods.get(name).Config, overrides)
               for name in ("fpfh-ransac", "fpfh-sc2pcr", "fpfh-mac")]
    assert all(isinstance(c, FpfhFeaturesConfig) and c.voxel_size == 0.5 for c in configs)
    matches = [fpfh_correspondences(source, target, c) for c in configs]
    for other in matches[1:]:
        np.testing.assert_array_equal(other.source, matches[0].source)
        np.testing.assert_array_equal(other.target, matches[0].target)
    assert matches[0].info["correspondences"] == 1500
    coarse = fpfh_correspondences(source, target, FpfhFeaturesConfig(voxel_size=1.0, max_keypoints=0))
    assert coarse.info["source_points"] < matches[0].info["source_points"]


def test_front_end_is_deterministic_for_a_seed_and_mutual_filter_is_symmetric():
    (source, target), _ = _street()
    coarse = {"voxel_size": 0.5, "normal_radius": 1.0, "feature_radius": 2.5, "max_keypoints": 1000}
    cfg = FpfhFeaturesConfig(**coarse, seed=7)
    a, b = fpfh_correspondences(source, target, cfg), fpfh_correspondences(source, target, cfg)
    np.testing.assert_array_equal(a.source, b.source)
    other = fpfh_correspondences(source, target, FpfhFeaturesConfig(**coarse, seed=8))
    assert not np.array_equal(a.source, other.source)
    mutual = fpfh_correspondences(source, target, FpfhFeaturesConfig(**coarse, seed=7, mutual_filter=True))
    assert 0 < mutual.info["correspondences"] < a.info["correspondences"]


@pytest.mark.parametrize("name", ["fpfh-sc2pcr", "fpfh-mac"])
def test_methods_are_deterministic_for_a_seed(name):
    (source, target), _ = _street(seed=1)
    cls = methods.get(name)
    from .test_methods import FAST

    cfg = config_mod.build(cls.Config, {**FAST[name], "seed": 3})
    first, second = cls(cfg).register(source, target), cls(cfg).register(source, target)
    np.testing.assert_array_equal(first.T, second.T)
    assert first.info == second.info


@pytest.mark.parametrize("name, key, value, needle", [
    ("fpfh-sc2pcr", "k2", "40", r"k2 \(40\) must not exceed k1"),
    ("fpfh-sc2pcr", "ratio", "1.5", "ratio"),
    ("fpfh-sc2pcr", "d_thre", "0", "d_thre"),
    ("fpfh-mac", "min_clique_size", "2", "min_clique_size must be >= 3"),
    ("fpfh-mac", "compatibility_cutoff", "0", "compatibility_cutoff"),
    ("fpfh-mac", "voxel_size", "-1", "voxel_size"),
    ("genz-icp", "min_range", "200", "min_range"),
    ("genz-icp", "planarity_threshold", "2", "planarity_threshold"),
])
def test_bad_configs(name, key, value, needle):
    with pytest.raises(ConfigError, match=needle):
        config_mod.build(methods.get(name).Config, {key: value})


def test_bad_config_is_a_one_line_cli_error():
    from regbench.cli import main

    result = CliRunner().invoke(main, ["run", "--method", "fpfh-mac", "--split", "sim", "--limit", "1",
                                       "-o", "min_clique_size=2"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert [line for line in result.output.splitlines() if line.startswith("error:")], result.output


def test_registry_names_and_lazy_imports():
    code = ("import sys\nfrom regbench.registry import methods\n"
            "names = ['fpfh-sc2pcr', 'fpfh-mac', 'genz-icp']\n"
            "assert all(n in methods.names() for n in names)\n"
            "assert [methods.get(n).name for n in names] == names\n"
            "loaded = [m for m in ('open3d', 'igraph', 'genz_icp') if m in sys.modules]\n"
            "assert not loaded, loaded\n"
            "m = methods.get('fpfh-mac')(); m.warm_up(); assert 'igraph' in sys.modules\n"
            "g = methods.get('genz-icp')(); g.warm_up(); assert 'genz_icp' in sys.modules\nprint('OK')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "OK", out.stderr
