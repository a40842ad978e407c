"""Perturbations: statistics that could fail, weather physics trends, determinism, records and bad parameters."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from regbench import se3
from regbench.core import Cloud, Pair
from regbench.engine.runner import RunOptions, run
from regbench.errors import ConfigError, RegbenchError
from regbench.perturbations import _beams, _lidar
from regbench.perturbations.base import build
from regbench.runs.store import read_run

from .conftest import write_split

SENSOR_HEIGHT_M = 1.73
BEAMS = 32


def lidar_scan(seed: int = 0, columns: int = 1000, ring: bool = False, intensity: bool = True) -> Cloud:
    """A spinning-LiDAR sweep from the origin: BEAMS lasers over a ground plane inside a wall 15-35 m away.
    Every beam hits something and nothing is closer than the lowest beam's ground hit (about 4 m)."""
    rng = np.random.default_rng(seed)
    el = np.radians(np.linspace(-24.0, 2.0, BEAMS))
    az = rng.uniform(0, 2 * np.pi, columns)
    el_grid, az_grid = np.meshgrid(el, az, indexing="ij")
    directions = np.stack([np.cos(el_grid) * np.cos(az_grid), np.cos(el_grid) * np.sin(az_grid), np.sin(el_grid)], -1)
    wall = 25.0 + 10.0 * np.sin(3 * az_grid)
    ground = np.where(el_grid < 0, SENSOR_HEIGHT_M / np.maximum(-np.sin(el_grid), 1e-9), np.inf)
    ranges = np.minimum(wall / np.cos(el_grid), ground)
    attrs = {}
    if intensity:
        attrs["intensity"] = rng.uniform(0.05, 0.6, ranges.size).astype(np.float32)
    if ring:
        attrs["ring"] = np.repeat(np.arange(BEAMS), columns).astype(np.uint16)
    return Cloud((directions * ranges[..., None]).reshape(-1, 3), attrs)


def _pair(cloud: Cloud) -> Pair:
    return Pair("seq/000000-000001", cloud, Cloud(cloud.points.copy(), dict(cloud.attrs)), np.eye(4))


def _apply(name: str, cloud: Cloud, seed: int = 0, **params) -> tuple[Pair, dict]:
    params.setdefault("on", "source")
    pair = build(name, {k: str(v) for k, v in params.items()}).apply(_pair(cloud), np.random.default_rng(seed))
    return pair, pair.meta["perturbations"][-1]


# ---------------------------------------------------------------------------------------------- gaussian / se3

def test_gaussian_noise_has_the_asked_sigma_and_respects_clip_and_side():
    cloud = lidar_scan(columns=300)
    pair, record = _apply("gaussian", cloud, sigma=0.25)
    noise = pair.source.points - cloud.points
    assert noise.std() == pytest.approx(0.25, rel=0.02)
    assert abs(noise.mean()) < 0.01
    assert record["source"]["measured_sigma"] == pytest.approx(noise.std(), rel=1e-3)
    np.testing.assert_array_equal(pair.target.points, cloud.points)
    clipped, _ = _apply("gaussian", cloud, sigma=1.5, clip=0.5)
    assert np.abs(clipped.source.points - cloud.points).max() <= 0.5 + 1e-4


def test_se3_draws_cover_the_papers_ranges_uniformly():
    perturbation = build("se3")
    rng = np.random.default_rng(3)
    draws = np.array([perturbation.draw(rng) for _ in range(1000)])
    yaw, pitch, roll = Rotation.from_matrix(draws[:, :3, :3]).as_euler("ZYX", degrees=True).T
    t = draws[:, :3, 3]
    for values, low, high in ((t[:, 0], -1, 1), (t[:, 1], -2, 2), (t[:, 2], -0.5, 0.5),
                              (roll, 0, 2), (pitch, 0, 2), (yaw, 0, 15)):
        assert values.min() >= low - 1e-9 and values.max() <= high + 1e-9
        # uniform: every tenth of the range holds about a tenth of the draws (binomial sd 0.0095)
        share = np.histogram(values, bins=10, range=(low, high))[0] / len(values)
        assert np.abs(share - 0.1).max() < 0.04, (low, high, share)


def test_se3_same_scan_shares_no_point_and_ground_truth_maps_source_onto_target():
    cloud = lidar_scan(columns=300)
    out = build("se3").apply(_pair(cloud), np.random.default_rng(1))
    record = out.meta["perturbations"][-1]
    assert out.gt_provenance == "synthetic"
    n = len(cloud)
    assert record["source_points"] == len(out.source) and abs(len(out.source) / n - 0.5) < 0.02
    assert abs(len(out.target) / n - 0.5) < 0.02
    moved_back = se3.apply(out.T_gt, out.source.points)
    # every source point lies on the scan, none on a target point
    original = cKDTree(cloud.points)
    assert original.query(moved_back)[0].max() < 1e-3
    assert cKDTree(out.target.points).query(moved_back)[0].min() > 1e-6
    np.testing.assert_allclose(se3.from_3x4_row(record["T"]), out.T_gt, atol=1e-12)


def test_se3_compose_keeps_the_real_pair_consistent():
    cloud = lidar_scan(columns=200)
    T0 = se3.make_T(se3.rot_z(0.1), [1.0, 0.5, 0.0])
    pair = Pair("p", cloud.with_points(se3.apply(se3.inv(T0), cloud.points)), cloud, T0)
    out = build("se3", {"mode": "compose"}).apply(pair, np.random.default_rng(2))
    np.testing.assert_allclose(se3.apply(out.T_gt, out.source.points), cloud.points, atol=1e-3)
    assert not np.allclose(out.T_gt, T0) and out.gt_provenance == "official+synthetic"


# ---------------------------------------------------------------------------------------------- weather

def _weather_counts(name: str, key: str, values, seed: int = 0) -> list[tuple[int, int]]:
    """(real returns no longer reported where they were, output points closer than 3.5 m) per value."""
    cloud = lidar_scan(seed=seed)
    out = []
    for value in values:
        pair, record = _apply(name, cloud, seed=seed, **{key: value})
        draws = record["source"]
        near = int((np.linalg.norm(pair.source.points, axis=1) < 3.5).sum())
        assert draws["beams"] == len(cloud) and draws["lost"] + draws["spurious"] + draws["kept"] == len(cloud)
        out.append((draws["beams"] - draws["kept"], near))
    return out


@pytest.mark.parametrize("name, key, values", [
    ("rain", "rate", (5, 25, 100)),
    ("snow", "rate", (0.5, 1.5, 4.0)),
    ("fog", "visibility", (1000, 200, 50)),
])
def test_worse_weather_removes_more_returns_and_adds_more_near_clutter(name, key, values):
    counts = _weather_counts(name, key, values)
    removed, near = zip(*counts)
    assert removed[0] < removed[1] < removed[2], counts
    assert near[0] < near[1] < near[2], counts
    assert near[2] > 20, counts  # the clutter is real, not a handful of strays


@pytest.mark.parametrize("name, key, value", [("rain", "rate", 0), ("snow", "rate", 0), ("fog", "visibility", "inf")])
def test_no_weather_changes_nothing(name, key, value):
    cloud = lidar_scan(columns=300)
    pair, record = _apply(name, cloud, **{key: value})
    np.testing.assert_array_equal(pair.source.points, cloud.points)
    np.testing.assert_array_equal(pair.source.attrs["intensity"], cloud.attrs["intensity"])
    assert record["source"]["lost"] == record["source"]["spurious"] == 0


def test_fog_with_a_huge_visibility_is_nearly_clear():
    cloud = lidar_scan(columns=300)
    pair, record = _apply("fog", cloud, visibility="1000km")
    assert record["visibility"] == 1e6 and len(pair.source) == len(cloud)
    moved = np.linalg.norm(pair.source.points - cloud.points, axis=1)
    assert moved.max() < 5e-3 and np.median(moved) < 1e-4  # millimetres of extra range noise at most
    assert record["source"]["mean_transmittance"] > 0.999


def test_weather_scales_intensity_by_the_two_way_transmittance_and_keeps_beam_directions():
    cloud = lidar_scan(columns=400)
    ranges = np.linalg.norm(cloud.points.astype(np.float64), axis=1)
    rho = cloud.attrs["intensity"].astype(np.float64)
    sensor = build("rain").params.sensor()
    alpha = 0.01
    echoes = _lidar.particle_echoes(ranges, alpha, _lidar.ExponentialSizes(8000.0, 4.1 * 20**-0.21), 0.02, sensor,
                                    np.random.default_rng(0))
    result = _lidar.apply(cloud.points, ranges, rho, alpha, echoes, sensor, np.random.default_rng(1))
    kept = cloud.points[result.keep]
    cos = np.einsum("ij,ij->i", kept, result.points) / np.linalg.norm(kept, axis=1)
    cos /= np.linalg.norm(result.points, axis=1)
    assert cos.min() > 1 - 1e-6  # every reported point lies on its own beam
    real = np.abs(np.linalg.norm(result.points, axis=1) - ranges[result.keep]) < 0.5
    expected = rho[result.keep] * np.exp(-2 * alpha * ranges[result.keep])
    np.testing.assert_allclose(result.reflectivity[real], expected[real], rtol=1e-6)
    assert result.draws["spurious"] > 0 and result.draws["lost"] > 0


def test_weather_without_intensity_assumes_a_reflectivity_and_8bit_intensity_keeps_its_scale():
    bare = lidar_scan(columns=200, intensity=False)
    pair, record = _apply("fog", bare, visibility=100)
    assert "intensity" not in pair.source.attrs and record["source"]["spurious"] > 0
    counts = lidar_scan(columns=200)
    counts.attrs["intensity"] = (counts.attrs["intensity"] * 255).astype(np.float32)
    pair, _ = _apply("rain", counts, rate=10)
    assert 1.0 < pair.source.attrs["intensity"].max() <= 255


# ---------------------------------------------------------------------------------------------- clutter / sampling

def test_outliers_add_the_asked_count_inside_the_box_after_the_original_points():
    cloud = lidar_scan(columns=200, ring=True)
    pair, record = _apply("outliers", cloud, fraction=0.1)
    added = int(round(0.1 * len(cloud)))
    assert len(pair.source) == len(cloud) + added and record["source"]["added"] == added
    np.testing.assert_array_equal(pair.source.points[: len(cloud)], cloud.points)
    clutter = pair.source.points[len(cloud):]
    assert (clutter >= cloud.points.min(0)).all() and (clutter <= cloud.points.max(0)).all()
    # uniform in the box: each half of every axis holds about half of the outliers
    middle = (cloud.points.min(0) + cloud.points.max(0)) / 2
    assert np.abs((clutter < middle).mean(axis=0) - 0.5).max() < 0.05
    assert set(pair.source.attrs) == {"intensity", "ring"} and len(pair.source.attrs["ring"]) == len(pair.source)
    fixed, _ = _apply("outliers", cloud, count=37, margin_m="2m")
    assert len(fixed.source) == len(cloud) + 37
    assert (fixed.source.points[len(cloud):] >= cloud.points.min(0) - 2.0001).all()


def test_dropout_of_points_removes_the_asked_fraction():
    cloud = lidar_scan()
    pair, record = _apply("dropout", cloud, fraction=0.3)
    assert 1 - len(pair.source) / len(cloud) == pytest.approx(0.3, abs=0.01)
    assert record["source"]["removed"] == len(cloud) - len(pair.source)


@pytest.mark.parametrize("with_ring", [True, False])
def test_dropout_of_beams_removes_whole_lasers(with_ring):
    cloud = lidar_scan(columns=300, ring=with_ring)
    truth = np.repeat(np.arange(BEAMS), 300)
    pair, record = _apply("dropout", cloud, mode="beams", fraction=0.25)
    draws = record["source"]
    assert draws["rings"] == BEAMS and draws["ring_source"] == ("attribute" if with_ring else "elevation")
    assert len(draws["dropped_rings"]) == 8
    kept = cKDTree(pair.source.points).query(cloud.points)[0] < 1e-6
    per_beam = np.bincount(truth, weights=kept) / 300
    assert set(np.round(per_beam, 6)) <= {0.0, 1.0} and (per_beam == 0).sum() == 8


def test_ring_estimate_finds_the_beams_of_a_shared_origin_sensor():
    cloud = lidar_scan(columns=200)
    ring, count, source = _beams.rings(cloud)
    assert (count, source) == (BEAMS, "elevation")
    np.testing.assert_array_equal(ring, np.repeat(np.arange(BEAMS), 200))
    assert _beams.rings(cloud, beams=16)[1] == 16


def test_dropout_of_sectors_removes_that_share_of_the_azimuth():
    cloud = lidar_scan(columns=4000)
    pair, record = _apply("dropout", cloud, mode="sectors", fraction=0.25, sectors=3)
    assert 1 - len(pair.source) / len(cloud) == pytest.approx(0.25, abs=0.02)
    sectors = record["source"]["sectors_deg"]
    assert len(sectors) == 3
    az = _beams.azimuth_deg(cloud.points)
    removed = ~np.isin(np.arange(len(cloud)), cKDTree(cloud.points).query(pair.source.points)[1])
    for start, end in sectors:
        inside = ((az - start) % 360) < ((end - start) % 360)
        assert removed[inside].mean() > 0.999


def test_subsample_to_n_points_and_to_a_voxel_grid():
    cloud = lidar_scan(columns=400, ring=True)
    pair, record = _apply("subsample", cloud, points=1024)
    assert len(pair.source) == 1024 and record["source"] == {"points_in": len(cloud), "points_out": 1024}
    index = cKDTree(cloud.points).query(pair.source.points)[1]
    assert (np.diff(index) > 0).all()  # original points, original order
    np.testing.assert_array_equal(pair.source.attrs["ring"], cloud.attrs["ring"][index])
    small = cloud.select(np.arange(500))
    assert len(_apply("subsample", small, points=1024)[0].source) == 500
    voxel, _ = _apply("subsample", cloud, points=0, voxel_m="50cm")
    cells = np.floor(voxel.source.points / 0.5).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(voxel.source)  # one point per voxel ...
    assert len(voxel.source) == len(np.unique(np.floor(cloud.points / 0.5).astype(np.int64), axis=0))  # ... each


def test_crop_keeps_the_field_of_view_and_range_band():
    cloud = lidar_scan(columns=2000)
    pair, record = _apply("crop", cloud, fov_deg=90, heading_deg=90, max_range_m=20)
    az = _beams.azimuth_deg(pair.source.points)
    assert ((az >= 45 - 1e-3) & (az <= 135 + 1e-3)).all()
    assert np.linalg.norm(pair.source.points, axis=1).max() <= 20
    assert len(pair.source) / len(cloud) < 0.25 and record["source"]["kept"] == len(pair.source)
    jittered = [_apply("crop", cloud, seed=s, fov_deg=120, heading_jitter_deg=30)[1]["source"]["heading_deg"]
                for s in range(20)]
    assert max(map(abs, jittered)) <= 30 and np.std(jittered) > 5


# ---------------------------------------------------------------------------------------------- contract

ALL = [("gaussian", {}), ("rain", {}), ("snow", {}), ("fog", {}), ("outliers", {}), ("dropout", {}),
       ("subsample", {}), ("crop", {}), ("dropout", {"mode": "beams"}), ("dropout", {"mode": "sectors"})]


@pytest.mark.parametrize("name, params", ALL)
def test_each_perturbation_is_seeded_records_itself_and_leaves_its_input_alone(name, params):
    cloud = lidar_scan(columns=200, ring=True)
    pair = _pair(cloud)
    before = pair.source.points.copy()
    perturbation = build(name, {**params, "on": "source"})
    a = perturbation.apply(pair, np.random.default_rng(5))
    b = perturbation.apply(pair, np.random.default_rng(5))
    np.testing.assert_array_equal(a.source.points, b.source.points)
    np.testing.assert_array_equal(pair.source.points, before)
    assert "perturbations" not in pair.meta
    record = a.meta["perturbations"][-1]
    assert record["name"] == name and "source" in record and "target" not in record
    np.testing.assert_array_equal(a.target.points, cloud.points)
    assert all(len(v) == len(a.source) for v in a.source.attrs.values())
    assert len(str(record)) < 2000  # summaries, not per-point arrays


@pytest.mark.parametrize("name, params, needle", [
    ("rain", {"rate": "-1"}, "rate must be in [0, 500] mm/h"),
    ("rain", {"rate": "10mm"}, "'mm' is not a unit of mm/h"),
    ("rain", {"rate": "lots"}, "must be a number in mm/h"),
    ("rain", {"rate": "nan"}, "NaN"),
    ("snow", {"rate": "80"}, "water equivalent"),
    ("fog", {"visibility": "50ft"}, "'ft' is not a unit of m"),
    ("fog", {"visibility": "0"}, "visibility must be > 0 metres"),
    ("fog", {"contrast": "1.5"}, "contrast is a threshold in (0, 1)"),
    ("rain", {"min_range_m": "200"}, "min_range_m < max_range_m"),
    ("rain", {"on": "sauce"}, "expected one of source, target, both"),
    ("outliers", {"fraction": "0"}, "nothing to add"),
    ("outliers", {"count": "-3"}, "count must be >= 0"),
    ("dropout", {"fraction": "1"}, "fraction is the share removed, in [0, 1)"),
    ("dropout", {"mode": "rings"}, "expected one of points, beams, sectors"),
    ("dropout", {"sectors": "3"}, "applies to mode=sectors only"),
    ("subsample", {"points": "0"}, "set points > 0 or voxel_m > 0"),
    ("subsample", {"voxel_m": "-0.3"}, "voxel_m must be in [0, 1000)"),
    ("crop", {"fov_deg": "400"}, "in (0, 360] degrees"),
    ("crop", {"fov_deg": "360"}, "nothing to crop"),
    ("crop", {"min_range_m": "30", "max_range_m": "20"}, "min_range_m < max_range_m"),
    ("se3", {"keep": "0.8"}, "share no point"),
    ("gaussian", {"sigma": "-1"}, "sigma must be in [0, 1000]"),
])
def test_invalid_parameters_and_units_are_rejected_clearly(name, params, needle):
    with pytest.raises(ConfigError) as info:
        build(name, params)
    assert needle in str(info.value)


def test_units_are_converted_to_the_canonical_ones():
    assert build("fog", {"visibility": "2km"}).params.visibility == 2000.0
    assert build("rain", {"rate": "0.5in/h"}).params.rate == pytest.approx(12.7)
    assert build("crop", {"fov_deg": "1.5708rad"}).params.fov_deg == pytest.approx(90.0, abs=1e-3)
    assert build("subsample", {"voxel_m": "30cm"}).params.voxel_m == pytest.approx(0.3)
    with pytest.raises(RegbenchError, match="unknown rain parameter 'rate_mm_h'"):
        build("rain", {"rate_mm_h": "3"})


def test_results_and_records_do_not_depend_on_worker_count(tiny_kitti, tmp_path):
    root, _, _ = tiny_kitti
    chain = ('[[perturb]]\nname = "rain"\nrate = 20.0\n'
             '[[perturb]]\nname = "outliers"\ncount = 50\non = "target"\n'
             '[[perturb]]\nname = "dropout"\nmode = "sectors"\nfraction = 0.2\n'
             '[[perturb]]\nname = "subsample"\npoints = 2000\n'
             '[[perturb]]\nname = "se3"\nmode = "compose"\n')
    split = write_split(tmp_path / "chain.toml", chain)
    frames = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        run(RunOptions.make(method="identity", split=str(split), data_root=str(root), out=out, threads=1,
                       workers=workers, seed=11, perturb=["gaussian:sigma=0.05,on=source"]))
        frames[workers] = read_run(out)[1].set_index("pair_id")
    cols = [f"gt_{k}" for k in range(12)] + ["rte_m", "rre_deg"]
    pd.testing.assert_frame_equal(frames[1][cols], frames[2][cols])
    assert list(frames[1]["meta"]) == list(frames[2]["meta"])
    names = [r["name"] for r in json.loads(frames[1]["meta"].iloc[0])["perturbations"]]
    assert names == ["rain", "outliers", "dropout", "subsample", "se3", "gaussian"]
    # the synthetic motion differs between pairs: the draws are per pair, not per run
    assert frames[1]["rte_m"].nunique() == len(frames[1])


def test_se3_compose_carries_the_initial_guess_along():
    """compose moves the source; a split's initial guess must still place it where it placed the old source."""
    from regbench import se3 as se3_math
    from regbench.core import Cloud, Pair
    from regbench.perturbations.base import build

    rng = np.random.default_rng(4)
    points = rng.normal(scale=10, size=(500, 3)).astype(np.float32)
    T_init = se3_math.make_T(se3_math.rot_z(0.2), [1.0, -2.0, 0.3])
    pair = Pair("p", Cloud(points), Cloud(points), np.eye(4), T_init=T_init)
    out = build("se3", {"mode": "compose"}).apply(pair, rng)
    np.testing.assert_allclose(se3_math.apply(out.T_init, out.source.points.astype(float)),
                               se3_math.apply(T_init, points.astype(float)), atol=1e-3)
    same = build("se3", {"mode": "same-scan"}).apply(pair, rng)
    np.testing.assert_allclose(same.T_init, np.eye(4))
