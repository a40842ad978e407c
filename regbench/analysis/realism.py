"""The realism battery: statistics of one set of LiDAR scans against another (the simulator against real scans),
each with a distance, so that "the simulator looks like real data" is a table of numbers.

Pure computation on numpy arrays: a :class:`Side` holds scans in the sensor frame (x forward, z up, origin at
the sensor), pairs with their ground truth and the per-frame poses of the drives; :func:`battery` turns two sides
into :class:`Statistic` rows. Reading the data is :mod:`regbench.analysis.sides`; the command is
``regbench analyze realism``. The formulas are in docs/datasets.md ("How real is the simulator").

Distances: Jensen-Shannon distance (base 2, in [0, 1]: 0 for equal histograms, 1 for disjoint ones) between two
histograms on the same bins, and Wasserstein-1 (the earth mover's distance, in the statistic's own unit) between
two samples of a scalar. Pair-level statistics are means over pairs; their distance is the absolute difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RANGE_BINS = np.arange(0.0, 122.0, 2.0)
ELEVATION_BINS = np.arange(-26.0, 4.01, 0.5)
INCIDENCE_BINS = np.arange(0.0, 90.01, 3.0)
NN_RANGE_BANDS = ((0.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))
GROUND_CELL_M = 2.0
GROUND_TOL_M = 0.2
GROUND_PLANE_TOL_M = 1.0
EIGEN_RADIUS_M = 1.0
EIGEN_NEIGHBOURS = 32
EIGEN_MIN_NEIGHBOURS = 8
SAMPLE = 3000  # query points per scan for the neighbourhood statistics
CONSISTENT_M = 0.6  # an FPFH match agrees with a transform when it maps its source within this of its target


@dataclass(frozen=True)
class Pair:
    """``T`` maps ``source`` (N, 3) into the frame of ``target`` (M, 3)."""

    name: str
    source: np.ndarray
    target: np.ndarray
    T: np.ndarray


@dataclass
class Side:
    """One side of the comparison.

    Attributes:
        name: what the side is (``sim``, ``kitti 00``).
        scans: scans in the sensor frame, float arrays (N, 3).
        near_pairs: pairs 2-4 m apart (identity consensus, FPFH inlier ratio).
        consecutive: consecutive pairs (ICP's bias along the motion).
        drives: per sequence, (F, 4, 4) world <- sensor poses of consecutive frames (10 Hz).
    """

    name: str
    scans: list[np.ndarray]
    near_pairs: list[Pair] = field(default_factory=list)
    consecutive: list[Pair] = field(default_factory=list)
    drives: list[np.ndarray] = field(default_factory=list)


@dataclass
class Statistic:
    """One row of the table: a statistic of both sides, the distance between them and what to plot.

    ``sim`` / ``real`` are one-line summaries; ``series`` holds, per side, either a histogram on ``bins``
    (``kind == "hist"``) or a sample (``kind == "sample"``) for the figure.
    """

    key: str
    title: str
    measure: str  # "JS", "W1 <unit>" or "|diff|"
    distance: float
    sim: str
    real: str
    kind: str = "hist"
    bins: np.ndarray | None = None
    series: dict[str, np.ndarray] = field(default_factory=dict)
    xlabel: str = ""


# -- distances --------------------------------------------------------------------------------------------------

def js_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen-Shannon distance, base 2, of two histograms (counts or shares) on the same bins."""
    from scipy.spatial.distance import jensenshannon

    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    if p.sum() <= 0 or q.sum() <= 0:
        return float("nan")
    return float(jensenshannon(p / p.sum(), q / q.sum(), base=2))


def w1_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Wasserstein-1 distance between two samples of a scalar (their unit)."""
    from scipy.stats import wasserstein_distance

    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if not len(a) or not len(b):
        return float("nan")
    return float(wasserstein_distance(a, b))


# -- per-scan statistics ----------------------------------------------------------------------------------------

def ranges(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points, axis=1)


def elevations_deg(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))


def ground_plane(points: np.ndarray) -> np.ndarray:
    """(a, b, c) of the ground plane z = a x + b y + c: least squares on the lowest point of each 2 m cell
    within 30 m, twice, the second time without the cells more than 0.3 m off the first fit (walls, cars)."""
    near = points[np.hypot(points[:, 0], points[:, 1]) < 30.0]
    lows = _cell_minima(near)
    keep = np.ones(len(lows), dtype=bool)
    coef = np.array([0.0, 0.0, float(np.median(lows[:, 2])) if len(lows) else 0.0])
    for _ in range(2):
        if keep.sum() < 3:
            break
        A = np.c_[lows[keep, :2], np.ones(keep.sum())]
        coef = np.linalg.lstsq(A, lows[keep, 2], rcond=None)[0]
        keep = np.abs(np.c_[lows[:, :2], np.ones(len(lows))] @ coef - lows[:, 2]) < 0.3
    return coef


def _cells(points: np.ndarray, cell: float) -> np.ndarray:
    """A cell index per point on a ``cell`` m grid in x, y."""
    ij = np.floor(points[:, :2] / cell).astype(np.int64)
    return np.unique(ij, axis=0, return_inverse=True)[1].ravel()


def _cell_minima(points: np.ndarray, cell: float = GROUND_CELL_M) -> np.ndarray:
    """The lowest point of every occupied cell."""
    if not len(points):
        return np.zeros((0, 3))
    idx = _cells(points, cell)
    order = np.lexsort((points[:, 2], idx))
    first = np.r_[True, idx[order][1:] != idx[order][:-1]]
    return points[order[first]]


def ground_mask(points: np.ndarray) -> np.ndarray:
    """Ground points: within 0.2 m above their 2 m cell's lowest point, in a cell whose lowest point lies within
    1 m of the ground plane (a car roof or a roof top is not ground)."""
    if not len(points):
        return np.zeros(0, dtype=bool)
    idx = _cells(points, GROUND_CELL_M)
    low = np.full(idx.max() + 1, np.inf)
    np.minimum.at(low, idx, points[:, 2])
    a, b, c = ground_plane(points)
    # the cell's lowest point against the plane under that point's own xy is close enough at 2 m cells
    off_plane = np.abs(low[idx] - (a * points[:, 0] + b * points[:, 1] + c))
    return (points[:, 2] - low[idx] < GROUND_TOL_M) & (off_plane < GROUND_PLANE_TOL_M)


def ground_roughness(points: np.ndarray, mask: np.ndarray | None = None, min_points: int = 6) -> np.ndarray:
    """Per 2 m cell of ground points (at least ``min_points``): the RMS residual of its least-squares plane, m."""
    g = points[ground_mask(points) if mask is None else mask]
    if len(g) < min_points:
        return np.zeros(0)
    idx = _cells(g, GROUND_CELL_M)
    order = np.argsort(idx, kind="stable")
    starts = np.flatnonzero(np.r_[True, idx[order][1:] != idx[order][:-1]])
    ends = np.r_[starts[1:], len(order)]
    out = []
    for s, e in zip(starts, ends):
        if e - s < min_points:
            continue
        c = g[order[s:e]]
        A = np.c_[c[:, :2] - c[:, :2].mean(0), np.ones(len(c))]
        res = c[:, 2] - A @ np.linalg.lstsq(A, c[:, 2], rcond=None)[0]
        out.append(np.sqrt(np.mean(res ** 2)))
    return np.array(out)


def _sample(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(n, k, replace=False)) if n > k else np.arange(n)


def eigen_features(points: np.ndarray, rng: np.random.Generator, radius: float = EIGEN_RADIUS_M,
                   sample: int = SAMPLE) -> np.ndarray:
    """(Q, 3) linearity (l1 - l2) / l1, planarity (l2 - l3) / l1 and scattering l3 / l1 of the covariance of each
    sampled point's neighbourhood (its 32 nearest within ``radius``, at least 8), l1 >= l2 >= l3."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    q = points[_sample(len(points), sample, rng)]
    d, nbr = tree.query(q, k=EIGEN_NEIGHBOURS, distance_upper_bound=radius)
    valid = np.isfinite(d)
    ok = valid.sum(1) >= EIGEN_MIN_NEIGHBOURS
    valid, nbr = valid[ok], np.where(valid[ok], nbr[ok], 0)
    P = points[nbr]  # (Q, K, 3)
    w = valid[..., None].astype(np.float64)
    mean = (P * w).sum(1) / w.sum(1)
    X = (P - mean[:, None]) * w
    C = np.einsum("qki,qkj->qij", X, X) / w.sum(1)[:, :, None]
    lam = np.linalg.eigvalsh(C)[:, ::-1]  # descending
    l1 = np.maximum(lam[:, 0], 1e-12)
    return np.c_[(lam[:, 0] - lam[:, 1]) / l1, (lam[:, 1] - lam[:, 2]) / l1, lam[:, 2] / l1]


def nn_spacing(points: np.ndarray) -> np.ndarray:
    """Each point's distance to its nearest other point, m."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return d[:, 1]


def incidence_deg(points: np.ndarray, voxel: float = 0.2, radius: float = 1.0, max_nn: int = 20) -> np.ndarray:
    """Angle between each (voxel-downsampled) point's surface normal and the ray that hit it, degrees (0: head
    on, 90: grazing). Normals by Open3D from the neighbours within ``radius`` (at most ``max_nn``)."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if voxel > 0:
        cloud = cloud.voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    p, n = np.asarray(cloud.points), np.asarray(cloud.normals)
    cos = np.abs(np.einsum("ij,ij->i", n, p)) / np.maximum(np.linalg.norm(p, axis=1), 1e-9)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def fpfh_descriptors(points: np.ndarray, rng: np.random.Generator, sample: int = SAMPLE):
    """(K, 3) keypoints and (K, 33) unit FPFH descriptors with the shared front end's settings (0.3 m voxels,
    normals within 0.6 m, descriptors within 1.5 m), ``sample`` keypoints drawn."""
    import open3d as o3d

    from ..methods._common import estimate_normals, open3d_cloud, search_param
    from ..methods.fpfh import FpfhFeaturesConfig

    cfg = FpfhFeaturesConfig()
    cloud = open3d_cloud(np.asarray(points, dtype=np.float64), cfg.voxel_size)
    estimate_normals(cloud, cfg.normal_radius, cfg.normal_max_nn)
    f = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(
        cloud, search_param(cfg.feature_radius, cfg.feature_max_nn)).data).T
    keep = _sample(len(f), sample, rng)
    f = f[keep] / (np.linalg.norm(f[keep], axis=1, keepdims=True) + 1e-6)
    return np.asarray(cloud.points)[keep], f


def lowe_ratio(descriptors: np.ndarray) -> np.ndarray:
    """Per descriptor: distance to its nearest other descriptor of the same scan over the distance to the second
    nearest (near 1: a repeated, undistinctive local shape; small: a unique one)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(descriptors).query(descriptors, k=3)
    return d[:, 1] / np.maximum(d[:, 2], 1e-12)


# -- pair-level and drive statistics ----------------------------------------------------------------------------

def consistent(T: np.ndarray, source: np.ndarray, target: np.ndarray, radius: float = CONSISTENT_M) -> np.ndarray:
    return np.linalg.norm(source @ T[:3, :3].T + T[:3, 3] - target, axis=1) < radius


@dataclass(frozen=True)
class Consensus:
    matches: int
    truth: int  # matches consistent with the ground truth
    identity: int  # matches consistent with the identity

    @property
    def identity_share(self) -> float:
        return self.identity / max(self.truth, 1)

    @property
    def inlier_ratio(self) -> float:
        return self.truth / max(self.matches, 1)


def consensus(pair: Pair) -> Consensus:
    """The shared FPFH front end's matches on the pair, counted against the truth and the identity."""
    from ..methods.fpfh import FpfhFeaturesConfig, fpfh_correspondences

    m = fpfh_correspondences(pair.source, pair.target, FpfhFeaturesConfig())
    return Consensus(len(m.source), int(consistent(pair.T, m.source, m.target).sum()),
                     int(consistent(np.eye(4), m.source, m.target).sum()))


def along_motion(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Signed error of the estimated translation along the true one, as a share of the motion (negative: short
    of it, toward the identity)."""
    t = T_gt[:3, 3]
    motion = np.linalg.norm(t)
    return float((T_est[:3, 3] - t) @ t / motion ** 2) if motion > 1e-6 else float("nan")


def icp_bias(pair: Pair, kind: str) -> float:
    """``icp`` (point-to-point) or ``icp-p2l`` with regbench's defaults, from the identity: :func:`along_motion`."""
    from ..methods.open3d_icp import IcpConfig, PointToPlaneICP, PointToPointICP, SurfaceIcpConfig

    method = PointToPointICP(IcpConfig()) if kind == "icp" else PointToPlaneICP(SurfaceIcpConfig())
    return along_motion(method.register(pair.source, pair.target).T, pair.T)


def drive_steps(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per consecutive frame pair: the distance travelled (m) and the angle turned (deg) of inv(W_k) W_k+1."""
    rel = np.linalg.inv(poses[:-1]) @ poses[1:]
    step = np.linalg.norm(rel[:, :3, 3], axis=1)
    cos = (np.trace(rel[:, :3, :3], axis1=1, axis2=2) - 1) / 2
    return step, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# -- the battery ------------------------------------------------------------------------------------------------

def _hist(values: np.ndarray, bins: np.ndarray) -> np.ndarray:
    return np.histogram(np.clip(values, bins[0], bins[-1] - 1e-9), bins)[0].astype(np.float64)


def _q(v: np.ndarray, fmt: str = "{:.3g}") -> str:
    if not len(v):
        return "n/a"
    lo, med, hi = np.percentile(v, [25, 50, 75])
    return f"median {fmt.format(med)} (IQR {fmt.format(lo)}-{fmt.format(hi)})"


def _hist_stat(key, title, bins, sim_values, real_values, xlabel, summary) -> Statistic:
    hs, hr = _hist(sim_values, bins), _hist(real_values, bins)
    return Statistic(key, title, "JS", js_distance(hs, hr), summary(sim_values), summary(real_values),
                     bins=bins, series={"sim": hs / max(hs.sum(), 1), "real": hr / max(hr.sum(), 1)}, xlabel=xlabel)


def _sample_stat(key, title, unit, sim_values, real_values, xlabel, fmt="{:.3g}") -> Statistic:
    return Statistic(key, title, f"W1 {unit}".strip(), w1_distance(sim_values, real_values), _q(sim_values, fmt),
                     _q(real_values, fmt), kind="sample", series={"sim": sim_values, "real": real_values},
                     xlabel=xlabel)


def scan_facts(points: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Every per-scan quantity the battery compares, for one scan."""
    points = np.asarray(points, dtype=np.float64)
    g = ground_mask(points)
    r = ranges(points)
    spacing = nn_spacing(points)
    eig = eigen_features(points, rng)
    _, desc = fpfh_descriptors(points, rng)
    return {"points": np.array([len(points)]), "range": r, "elevation": elevations_deg(points),
            "ground_fraction": np.array([g.mean()]), "roughness": ground_roughness(points, g),
            "eigen_class": np.argmax(eig, axis=1), "planarity": eig[:, 1], "spacing": spacing, "spacing_range": r,
            "incidence": incidence_deg(points), "lowe": lowe_ratio(desc)}


def _pooled(facts: list[dict], key: str) -> np.ndarray:
    return np.concatenate([f[key] for f in facts]) if facts else np.zeros(0)


def battery(sim: Side, real: Side, seed: int = 0, progress=None) -> list[Statistic]:
    """Every statistic of both sides with its distance (see the module docstring)."""
    say = progress or (lambda text: None)
    facts = {}
    for side in (sim, real):
        rng = np.random.default_rng(seed)
        facts[side.name] = []
        for k, scan in enumerate(side.scans):
            say(f"{side.name}: scan {k + 1}/{len(side.scans)}")
            facts[side.name].append(scan_facts(scan, rng))
    fs, fr = facts[sim.name], facts[real.name]
    P = lambda facts_, key: _pooled(facts_, key)  # noqa: E731
    stats = [
        _sample_stat("points", "points per scan", "points", P(fs, "points"), P(fr, "points"), "points per scan",
                     "{:.0f}"),
        _hist_stat("range", "range histogram (2 m bins, 0-120 m)", RANGE_BINS, P(fs, "range"), P(fr, "range"),
                   "range (m)", lambda r: f"within 5 m {np.mean(r < 5):.1%}, beyond 80 m {np.mean(r > 80):.2%}, "
                                          f"median {np.median(r):.1f} m"),
        _hist_stat("elevation", "returns per elevation angle (0.5 deg bins): the per-beam return rate",
                   ELEVATION_BINS, P(fs, "elevation"), P(fr, "elevation"), "elevation (deg)",
                   lambda e: f"{np.mean(e > -8.5):.1%} above -8.5 deg (upper block)"),
        _sample_stat("ground_fraction", "ground fraction", "", P(fs, "ground_fraction"), P(fr, "ground_fraction"),
                     "share of a scan's points on the ground", "{:.1%}"),
        _sample_stat("roughness", "ground roughness (RMS off a 2 m cell's plane)", "m", P(fs, "roughness"),
                     P(fr, "roughness"), "RMS residual (m)", "{:.3f}"),
        _hist_stat("eigen", f"eigenvalue class at {EIGEN_RADIUS_M:g} m (linear, planar, scattered)",
                   np.arange(4) - 0.5, P(fs, "eigen_class"), P(fr, "eigen_class"), "0 linear, 1 planar, 2 scattered",
                   lambda c: ", ".join(f"{n} {np.mean(c == k):.0%}" for k, n in enumerate(("lin", "plan", "scat")))),
    ]
    bands = []
    for lo, hi in NN_RANGE_BANDS:
        def band(facts_):
            s, r = P(facts_, "spacing"), P(facts_, "spacing_range")
            return np.log10(np.maximum(s[(r >= lo) & (r < hi)], 1e-4))
        bands.append((lo, hi, band(fs), band(fr)))
    nn = Statistic("spacing", "nearest-neighbour spacing per range band (log10 m)", "W1 log10 m (mean of bands)",
                   float(np.nanmean([w1_distance(s, r) for _, _, s, r in bands])),
                   "; ".join(f"{lo:g}-{hi:g} m {10 ** np.median(s) * 100:.0f} cm" for lo, hi, s, _ in bands if len(s)),
                   "; ".join(f"{lo:g}-{hi:g} m {10 ** np.median(r) * 100:.0f} cm" for lo, hi, _, r in bands if len(r)),
                   kind="bands", series={f"{side} {lo:g}-{hi:g} m": v for lo, hi, s, r in bands
                                         for side, v in (("sim", s), ("real", r))}, xlabel="log10 NN spacing (m)")
    stats.append(nn)
    stats.append(_hist_stat("incidence", "incidence angle (3 deg bins)", INCIDENCE_BINS, P(fs, "incidence"),
                            P(fr, "incidence"), "incidence angle (deg)", lambda a: f"median {np.median(a):.0f} deg"))
    stats.append(_sample_stat("lowe", "FPFH distinctiveness: Lowe ratio nearest / second", "", P(fs, "lowe"),
                              P(fr, "lowe"), "d1 / d2", "{:.3f}"))
    stats += _pair_stats(sim, real, say)
    stats += _drive_stats(sim, real)
    return stats


def _mean_row(key, title, sim_values, real_values, fmt) -> Statistic:
    ms = float(np.nanmean(sim_values)) if len(sim_values) else float("nan")
    mr = float(np.nanmean(real_values)) if len(real_values) else float("nan")

    def summary(v, m) -> str:
        return f"mean {fmt.format(m)} over {len(v)} pairs (" + ", ".join(fmt.format(x) for x in v) + ")"

    return Statistic(key, title, "|diff|", abs(ms - mr), summary(sim_values, ms), summary(real_values, mr),
                     kind="sample", series={"sim": np.asarray(sim_values), "real": np.asarray(real_values)},
                     xlabel=title)


def _pair_stats(sim: Side, real: Side, say) -> list[Statistic]:
    cons, bias = {}, {}
    for side in (sim, real):
        cons[side.name] = []
        for k, pair in enumerate(side.near_pairs):
            say(f"{side.name}: FPFH consensus, pair {k + 1}/{len(side.near_pairs)}")
            cons[side.name].append(consensus(pair))
        for kind in ("icp", "icp-p2l"):
            say(f"{side.name}: {kind} on {len(side.consecutive)} consecutive pairs")
            bias[side.name, kind] = [icp_bias(pair, kind) for pair in side.consecutive]
    cs, cr = cons[sim.name], cons[real.name]
    return [
        _mean_row("identity_share", "identity consensus / truth consensus (pairs 2-4 m apart)",
                  [c.identity_share for c in cs], [c.identity_share for c in cr], "{:.2f}"),
        _mean_row("inlier_ratio", "FPFH inlier ratio at the true transform (pairs 2-4 m apart)",
                  [c.inlier_ratio for c in cs], [c.inlier_ratio for c in cr], "{:.3f}"),
        _mean_row("icp_bias", "point-to-point ICP: signed error along the motion / motion (consecutive pairs)",
                  bias[sim.name, "icp"], bias[real.name, "icp"], "{:+.3f}"),
        _mean_row("icp_p2l_bias", "point-to-plane ICP: signed error along the motion / motion (consecutive pairs)",
                  bias[sim.name, "icp-p2l"], bias[real.name, "icp-p2l"], "{:+.3f}"),
    ]


def _drive_stats(sim: Side, real: Side) -> list[Statistic]:
    steps = {side.name: [drive_steps(p) for p in side.drives if len(p) > 1] for side in (sim, real)}
    out = []
    for k, (key, title, unit) in enumerate((("speed", "drive: distance per frame (10 Hz)", "m"),
                                            ("yaw_rate", "drive: angle turned per frame", "deg"))):
        s = np.concatenate([x[k] for x in steps[sim.name]]) if steps[sim.name] else np.zeros(0)
        r = np.concatenate([x[k] for x in steps[real.name]]) if steps[real.name] else np.zeros(0)
        out.append(_sample_stat(key, title, unit, s, r, f"{title} ({unit})", "{:.3f}"))
    return out
