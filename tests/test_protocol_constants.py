"""Every constant a published number depends on, pinned: each test fails when its constant changes.

Thresholds and conventions of the metrics, the 10 m walk, the ground-truth recipes, the paper's input setting
and perturbations. Where a constant sits in a split file, the split is read too, so that an edit to either shows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from regbench import se3
from regbench.datasets import method_input, protocols, refine
from regbench.metrics import indoor as metrics_indoor
from regbench.metrics import pose_error as metrics
from regbench.metrics.pose_error import DEFAULT_THRESHOLDS, THRESHOLD_PRESETS, Thresholds, pair_errors, summarize
from regbench.split import Split, read_split_file


def _defaults(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls)}


def _errors(rre: float, rte: float) -> dict[str, np.ndarray]:
    zeros = np.zeros(1)
    return {"rre_deg": np.array([rre]), "rte_m": np.array([rte]),
            **{f"dr_{k}_deg": zeros for k in range(3)}, **{f"dt_{a}_m": zeros for a in "xyz"}}


def _recall(rre: float, rte: float, thresholds: Thresholds) -> float:
    return summarize(_errors(rre, rte), np.array([True]), thresholds=thresholds)["recall"]["rr"]


# ---------------------------------------------------------------- metrics

def test_recall_thresholds():
    """GeoTransformer's KITTI RR (5 deg, 2 m; also the PosDiffNet script) and MAC's (5 deg, 0.6 m)."""
    assert (Thresholds().rot_deg, Thresholds().trans_m, Thresholds().name) == (5.0, 2.0, "geotransformer")
    assert DEFAULT_THRESHOLDS == Thresholds(5.0, 2.0, "geotransformer")
    assert THRESHOLD_PRESETS["mac"] == Thresholds(5.0, 0.6, "mac")
    assert set(THRESHOLD_PRESETS) == {"geotransformer", "mac"}


@pytest.mark.parametrize("preset", ["geotransformer", "mac"])
def test_recall_success_is_strictly_below_both_thresholds(preset):
    t = THRESHOLD_PRESETS[preset]
    below = np.nextafter(t.rot_deg, 0), np.nextafter(t.trans_m, 0)
    assert _recall(*below, t) == 1.0
    assert _recall(t.rot_deg, below[1], t) == 0.0  # RRE == threshold: a miss (strict <)
    assert _recall(below[0], t.trans_m, t) == 0.0  # RTE == threshold: a miss
    assert summarize(_errors(*below), np.array([False]), thresholds=t)["recall"]["rr"] == 0.0  # failed: a miss


def test_default_summary_uses_geotransformer_thresholds():
    assert _recall(4.9, 1.9, DEFAULT_THRESHOLDS) == 1.0
    assert summarize(_errors(4.9, 1.9), np.array([True]))["recall"]["rr"] == 1.0
    assert summarize(_errors(4.9, 2.1), np.array([True]))["recall"]["rr"] == 0.0


def test_paper_convention_euler_order_zyx_degrees():
    """DCP's npmat2euler: scipy's extrinsic 'zyx' in degrees, R = Rx(c) Ry(b) Rz(a) -> (a, b, c); the intrinsic
    'ZYX' (or any other order) gives other numbers for this rotation."""
    assert metrics.EULER_ORDER == "zyx"
    T = se3.make_T(se3.rot_x(np.radians(1.0)) @ se3.rot_y(np.radians(2.0)) @ se3.rot_z(np.radians(3.0)))
    errors = pair_errors(T, np.eye(4))
    np.testing.assert_allclose([errors[f"dr_{k}_deg"] for k in range(3)], [3.0, 2.0, 1.0], atol=1e-9)


def test_indoor_recall_threshold():
    """3DMatch: xi^T Sigma xi / Sigma[0,0] < 0.2^2; consecutive fragments never count."""
    import inspect

    assert inspect.signature(metrics_indoor.summarize_stored).parameters["threshold_m"].default == 0.2
    ok = metrics_indoor.summarize_stored(["s/000000-000002", "s/000000-000001"], np.array([0.2 ** 2 * 0.999, 0.0]),
                                         np.array([False, False]))
    assert ok["rr"] == 1.0 and ok["pairs"] == 1
    assert metrics_indoor.summarize_stored(["s/000000-000002"], np.array([0.2 ** 2]), np.array([False]))["rr"] == 0


# ---------------------------------------------------------------- the 10 m protocol

def test_distance_walk_constants():
    """FCGF's walk: more than 10 m (strict), within the next 100 frames, one step back."""
    assert _defaults(protocols.DistanceParams) == {"exclude": (), "min_dist_m": 10.0, "window": 100,
                                                     "step_back": True}
    _, raw = read_split_file("kitti-10m")
    assert raw["protocol"] == {"name": "distance", "min_dist_m": 10.0, "window": 100,
                               "exclude": ["08/000058-000015"]}
    assert raw["dataset"]["sequences"] == ["08", "09", "10"] and raw["scans"]["voxel_m"] == 0.3
    xs = [0.0, 5.0, 10.0, 10.5, 20.0]  # frame 2 is exactly 10 m away: not "more than"
    poses = np.stack([se3.make_T(t=[x, 0, 0]) for x in xs])
    assert protocols.distance(list(range(5)), poses, protocols.DistanceParams()) == [(0, 2)]  # 10.5 m, back one
    far = np.stack([se3.make_T(t=[20.0 * (k >= 101), 0, 0]) for k in range(103)])
    assert protocols.distance(list(range(103)), far, protocols.DistanceParams())[0] == (2, 100)  # [i, i + 100)


# ---------------------------------------------------------------- ground truth

def test_refinement_recipes():
    assert refine.RECIPES == ("none", "icp", "fcgf")
    assert _defaults(refine.GtParams) == {"refine": "none", "icp_voxels_m": (0.5, 0.25, 0.1),
                                          "icp_max_dist_m": (1.5, 0.6, 0.25), "icp_iterations": 100}
    assert (refine.CONVERGED_M, refine.CONVERGED_DEG) == (1e-3, 0.01)
    assert (refine.FCGF_QUANTIZATION_M, refine.FCGF_MAX_DIST_M, refine.FCGF_ITERATIONS) == (0.05, 0.2, 200)
    np.testing.assert_array_equal(refine.FCGF_VELO2CAM[0], [7.533745e-03, -9.999714e-01, -6.166020e-04,
                                                            -4.069766e-03])
    np.testing.assert_array_equal(refine.FCGF_VELO2CAM[:3, 3], [-4.069766e-03, -7.631618e-02, -2.717806e-01])
    assert read_split_file("kitti-10m")[1]["gt"] == {"refine": "icp"}


# ---------------------------------------------------------------- the paper's input setting and perturbations

def test_paper_input_setting():
    assert method_input.PAPER_POINTS == 1024
    assert _defaults(method_input.InputParams) == {"points": 0, "sampling": "random", "pad": True}
    for name in ("kitti-paper", "sim-paper", "sim-noise-paper", "boreas-sunny-paper"):
        assert read_split_file(name)[1]["input"] == {"points": 1024, "sampling": "random", "pad": True}, name
    # padding repeats point n // 6, as the released loader's supply_idx
    cloud = method_input.Cloud(np.arange(90, dtype=np.float32).reshape(30, 3))
    padded = method_input.sample_cloud(cloud, method_input.InputParams(points=32), np.random.default_rng(0))
    np.testing.assert_array_equal(padded.points[30:], cloud.points[[5, 5]])


def test_perturbation_constants():
    """Noise sigma 0.25 m (the KITTI noise table); SE(3) ranges x+-1, y+-2, z+-0.5 m, roll/pitch 0-2, yaw 0-15."""
    from regbench.perturbations.noise import GaussianParams
    from regbench.perturbations.synthetic_se3 import SE3Params

    assert GaussianParams().sigma == 0.25 and GaussianParams().clip == 0.0
    p = SE3Params()
    assert (p.x_m, p.y_m, p.z_m, p.roll_deg, p.pitch_deg, p.yaw_deg) == (1.0, 2.0, 0.5, 2.0, 2.0, 15.0)
    for name in ("kitti-noise", "sim-noise", "kitti-noise-paper"):
        assert read_split_file(name)[1]["perturb"] == [{"name": "gaussian", "sigma": 0.25}], name


def test_posdiffnet_protocol_splits():
    """Consecutive pairs of KITTI 10 (train 09); the Boreas test sequences by weather."""
    _, raw = read_split_file("kitti")
    assert raw["dataset"]["sequences"] == ["10"] and raw["protocol"] == {"name": "consecutive", "stride": 1}
    boreas = {"sunny": "boreas-2021-06-17-17-52", "night": "boreas-2021-09-14-20-00",
              "rain": "boreas-2021-04-29-15-55", "snow": "boreas-2021-01-26-11-22"}
    for weather, seq in boreas.items():
        assert read_split_file(f"boreas-{weather}")[1]["dataset"]["sequences"] == [seq]
    assert Split("sim").protocol == protocols.ConsecutiveParams()
