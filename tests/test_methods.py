"""The built-in classical methods: accuracy on a synthetic street, argument order, configs and lazy imports.

The scene is a small outdoor-like layout (ground, buildings, walls, poles) sampled twice independently, so that
source and target share surfaces but no points, as two LiDAR scans do.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from regbench import config as config_mod
from regbench.errors import ConfigError
from regbench.registry import methods
from regbench.se3 import apply, euler_zyx_to_R, inv, make_T

LOCAL = ["icp", "icp-p2l", "gicp", "small-gicp", "vgicp", "kiss-icp", "genz-icp"]
GLOBAL = ["fpfh-ransac", "fpfh-sc2pcr", "fpfh-mac", "kiss-matcher"]
# The FPFH front end at 0.5 m voxels and fewer keypoints keep the suite fast (the defaults are KITTI's 0.3 m).
FPFH_FAST = {"voxel_size": 0.5, "normal_radius": 1.0, "feature_radius": 2.5, "max_keypoints": 2500}
FAST = {name: FPFH_FAST for name in ("fpfh-ransac", "fpfh-sc2pcr", "fpfh-mac")}
FAST["fpfh-mac"] = {**FPFH_FAST, "max_correspondences": 1000}  # 2500 matches of the street: 1.5 M cliques
ALL = LOCAL + GLOBAL

# For each method, a field that must be > 0.
POSITIVE_FIELD = {
    "icp": "voxel_size",
    "icp-p2l": "normal_radius",
    "gicp": "max_correspondence_distance",
    "small-gicp": "downsampling_resolution",
    "vgicp": "voxel_resolution",
    "kiss-icp": "voxel_size",
    "genz-icp": "voxel_size",
    "fpfh-ransac": "feature_radius",
    "fpfh-sc2pcr": "d_thre",
    "fpfh-mac": "inlier_threshold",
    "kiss-matcher": "voxel_size",
}

BOXES = [  # (min corner, max corner): buildings, a kiosk, a bus shelter and two long walls
    ((-12, 5, 0), (-6, 11, 4)), ((4, 8, 0), (7, 17, 3)), ((10, -14, 0), (18, -9, 6)), ((-18, -12, 0), (-15, -2, 2.5)),
    ((-3, -6, 0), (-1, -4, 1.2)), ((14, 3, 0), (16, 5, 8)), ((-24, 18, 0), (6, 18.3, 3)), ((20, -20, 0), (20.3, 0, 2)),
]
POLES = [(2, 2, 0.3, 4), (-8, -3, 0.25, 5), (9, -3, 0.4, 3), (-4, 14, 0.3, 6), (0, -15, 0.5, 4), (-20, 6, 0.2, 5)]


def _box_surface(rng: np.random.Generator, n: int, lo: tuple, hi: tuple) -> np.ndarray:
    """n points on the four sides and the roof of an axis-aligned box, uniform by area."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    faces = [(0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1]), (2, hi[2])]
    areas = np.array([np.prod(np.delete(size, axis)) for axis, _ in faces])
    parts = []
    for (axis, value), count in zip(faces, rng.multinomial(n, areas / areas.sum())):
        p = lo + rng.random((count, 3)) * size
        p[:, axis] = value
        parts.append(p)
    return np.concatenate(parts)


def _pole(rng: np.random.Generator, n: int, x: float, y: float, r: float, h: float) -> np.ndarray:
    a = rng.random(n) * 2 * np.pi
    return np.stack([x + r * np.cos(a), y + r * np.sin(a), rng.random(n) * h], axis=1)


def street(rng: np.random.Generator, n: int = 30_000, noise: float = 0.01) -> np.ndarray:
    """One independent sampling (n points, float32) of the scene, with Gaussian noise of ``noise`` metres."""
    ground = (rng.random((int(0.4 * n), 2)) - 0.5) * 50
    parts = [np.c_[ground, 0.05 * np.sin(ground[:, 0] / 7.0)]]  # a gently rolling road surface
    parts += [_box_surface(rng, int(0.5 * n / len(BOXES)), lo, hi) for lo, hi in BOXES]
    parts += [_pole(rng, int(0.1 * n / len(POLES)), *pole) for pole in POLES]
    points = np.concatenate(parts)
    return (points + rng.normal(0.0, noise, points.shape)).astype(np.float32)


def make_pair(T_gt: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(source, target) with target ~ T_gt @ source, each an independent sampling of the street."""
    rng = np.random.default_rng(seed)
    target = street(rng)
    source = apply(inv(T_gt), street(rng))
    return source, target


def errors(T: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees)."""
    R_delta = T[:3, :3].T @ T_gt[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(R_delta) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3])), float(angle)


def run(name: str, source: np.ndarray, target: np.ndarray, **overrides):
    cls = methods.get(name)
    overrides = {**FAST.get(name, {}), **overrides}
    return cls(config_mod.build(cls.Config, overrides), threads=2).register(source, target)


SMALL_MOTION = make_T(euler_zyx_to_R(np.radians(4.0), np.radians(0.5), np.radians(-0.3)), [0.8, -0.4, 0.05])
LARGE_YAW = make_T(euler_zyx_to_R(np.radians(60.0), 0.0, 0.0), [1.0, 0.5, 0.0])


@pytest.fixture(scope="module")
def small_motion_pair() -> tuple[np.ndarray, np.ndarray]:
    return make_pair(SMALL_MOTION)


@pytest.fixture(scope="module")
def large_yaw_pair() -> tuple[np.ndarray, np.ndarray]:
    return make_pair(LARGE_YAW, seed=1)


@pytest.mark.parametrize("name", ALL)
def test_recovers_small_motion(name: str, small_motion_pair) -> None:
    estimate = run(name, *small_motion_pair)
    assert estimate.T.dtype == np.float64 and estimate.T.shape == (4, 4)
    json.dumps(estimate.info)  # small and JSON-able
    t_err, r_err = errors(estimate.T, SMALL_MOTION)
    t_tol, r_tol = (0.1, 1.0) if name in LOCAL else (0.3, 2.0)
    assert t_err < t_tol and r_err < r_tol, f"{name}: {t_err:.3f} m, {r_err:.3f} deg, info {estimate.info}"


@pytest.mark.parametrize("name", ALL)
def test_argument_order(name: str) -> None:
    # The source sits 0.6 m behind the target along x, so the answer is +0.6 m; a method that swaps source and
    # target (small_gicp and KISS-Matcher order them differently) would return -0.6 m.
    T_gt = make_T(t=[0.6, 0.0, 0.0])
    estimate = run(name, *make_pair(T_gt, seed=2))
    assert estimate.T[0, 3] == pytest.approx(0.6, abs=0.2), f"{name}: t = {estimate.T[:3, 3]}"


@pytest.mark.parametrize("name", GLOBAL)
def test_global_methods_recover_a_large_yaw(name: str, large_yaw_pair) -> None:
    t_err, r_err = errors(run(name, *large_yaw_pair).T, LARGE_YAW)
    assert t_err < 0.3 and r_err < 2.0, f"{name}: {t_err:.3f} m, {r_err:.3f} deg"


def test_local_icp_fails_on_a_large_yaw(large_yaw_pair) -> None:
    # Makes the test above meaningful: the 60 degree pair is out of a local method's reach.
    _, r_err = errors(run("icp", *large_yaw_pair).T, LARGE_YAW)
    assert r_err > 10.0


def test_fpfh_ransac_is_deterministic_for_a_seed(large_yaw_pair) -> None:
    # Without refinement, so that it is RANSAC itself that must repeat; at one thread (a run's default): with more,
    # Open3D's threads draw their hypotheses from one shared generator in whatever order they get to it.
    cls = methods.get("fpfh-ransac")
    first, second = (cls(config_mod.build(cls.Config, {"refine": False, "seed": 3}), threads=1)
                     .register(*large_yaw_pair) for _ in range(2))
    np.testing.assert_array_equal(first.T, second.T)
    assert first.info == second.info


def test_refinement_is_reported_and_optional(small_motion_pair) -> None:
    coarse = run("fpfh-ransac", *small_motion_pair, refine=False)
    assert not any(key.startswith("refine_") for key in coarse.info)
    refined = run("kiss-matcher", *small_motion_pair, refine=True)
    assert refined.info["refine_fitness"] > 0.9
    t_err, r_err = errors(refined.T, SMALL_MOTION)
    assert t_err < 0.1 and r_err < 1.0


@pytest.mark.parametrize("name", ALL)
def test_config_is_exposed_and_validated(name: str) -> None:
    cls = methods.get(name)
    assert cls.name == name and cls.description and "\n" not in cls.description
    assert dataclasses.is_dataclass(cls.Config) and cls.Config.__dataclass_params__.frozen
    defaults = config_mod.describe(cls.Config)  # every field has a default
    assert defaults and all(type(value) in (int, float, bool, str) for value in defaults.values()), defaults
    key = POSITIVE_FIELD[name]
    assert getattr(config_mod.build(cls.Config, {key: "0.7"}), key) == 0.7
    for bad in ("0", "-1"):
        with pytest.raises(ConfigError, match=key):
            config_mod.build(cls.Config, {key: bad})


def test_max_range_crops_before_downsampling(small_motion_pair) -> None:
    full = run("icp", *small_motion_pair)
    cropped = run("icp", *small_motion_pair, max_range=10.0)
    assert 0 < cropped.info["source_points"] < full.info["source_points"] / 2


def test_cross_field_checks() -> None:
    with pytest.raises(ConfigError, match="min_range"):
        config_mod.build(methods.get("kiss-icp").Config, {"min_range": "120"})
    with pytest.raises(ConfigError, match="ransac_n"):
        config_mod.build(methods.get("fpfh-ransac").Config, {"ransac_n": "2"})
    with pytest.raises(ConfigError, match="confidence"):
        config_mod.build(methods.get("fpfh-ransac").Config, {"confidence": "1.5"})


def test_importing_the_methods_loads_no_native_library() -> None:
    code = (  # in a fresh interpreter: this one has long loaded them
        "import sys\n"
        "import regbench.methods._common, regbench.methods.open3d_icp, regbench.methods.small_gicp\n"
        "import regbench.methods.kiss_icp, regbench.methods.fpfh, regbench.methods.kiss_matcher\n"
        "import regbench.methods.sc2pcr, regbench.methods.mac, regbench.methods.genz_icp\n"
        "from regbench.registry import methods\n"
        f"[methods.get(name) for name in {ALL!r}]\n"
        "loaded = [m for m in ('open3d', 'small_gicp', 'kiss_icp', 'kiss_matcher', 'igraph', 'genz_icp')"
        " if m in sys.modules]\n"
        "assert not loaded, loaded\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_warm_up_imports_the_native_library_before_any_pair():
    import subprocess
    import sys

    code = ("import sys\nfrom regbench.registry import methods\n"
            "for name, lib in [('icp-p2l', 'open3d'), ('vgicp', 'small_gicp'), ('kiss-icp', 'kiss_icp'),"
            " ('kiss-matcher', 'kiss_matcher')]:\n"
            "    m = methods.get(name)()\n    assert lib not in sys.modules, lib\n    m.warm_up()\n"
            "    assert lib in sys.modules, lib\nprint('OK')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "OK", out.stderr
