"""Ground truth refined by ICP, as the KITTI registration protocol does it (FCGF, Predator, GeoTransformer).

The official KITTI poses are visibly wrong on some frames (../shared/data/README.md), so each pair's ground truth
can be refined by ICP started from the official pose (``gt.refine``). Two recipes:

``icp`` (the default, accurate to a few millimetres on the shared KITTI frames 0-5): multi-scale point-to-plane
ICP (Open3D) on the raw scans voxelised at 0.5, 0.25 and 0.1 m, with correspondence distances 1.5, 0.6 and
0.25 m, each level started from the last; then a convergence check (the finest level run once more must move
the transform by less than 1 mm and 0.01 deg); the pair's median point-to-plane residual and the check's outcome
are recorded with it. The correction D (estimated after moving the source by the initial pose M, in the target
frame) is composed as ``D @ M``.

``fcgf`` (FCGF's ``KITTIPairDataset.__getitem__`` exactly, so that it reproduces the published transforms, for
users who must compare with published numbers): one point per 5 cm cell of the raw scans, the initial pose in
FCGF's hard-coded velodyne -> cam0 calibration (KITTI datasets), Open3D point-to-point ICP with a 0.2 m
correspondence distance and 200 iterations from the identity, composed FCGF's way, ``M @ D``: the correction on
the wrong side, which only looks right while M is nearly the identity. Point-to-point ICP on such scans is biased
by a few centimetres (see docs/datasets.md for the measured distances).

Each refined pair is computed once and cached under ``<cache>/gt-icp/`` by the content of both scans, the initial
transform and the recipe with its parameters, as a small JSON file written atomically; the pair's provenance says
it was refined and how.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .. import se3
from ..errors import ConfigError, DataWarning
from .pairlist import PairEntry
from .protocols import pair_id
from .roots import cache_root
from .scan_cache import ScanCache, atomic_write

# v2: the accurate multi-scale recipe became ``icp``; FCGF's is ``fcgf``
REFINE_VERSION = 2
REFINED = "icp-refined"
RECIPES = ("none", "icp", "fcgf")

#: The convergence check of the ``icp`` recipe: the finest level run again moves T by less than this.
CONVERGED_M, CONVERGED_DEG = 1e-3, 0.01
#: FCGF's recipe (lib/data_loaders.py, KITTIPairDataset.__getitem__): 5 cm quantisation, 0.2 m, 200 iterations.
FCGF_QUANTIZATION_M, FCGF_MAX_DIST_M, FCGF_ITERATIONS = 0.05, 0.2, 200
#: FCGF's hard-coded velodyne -> cam0 calibration (``KITTIPairDataset.velo2cam``, used for every sequence).
FCGF_VELO2CAM = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
                          [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
                          [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01],
                          [0.0, 0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class GtParams:
    """Ground truth of the pairs (``-s gt.refine=icp``, or ``-s gt_refine=icp``).

    Attributes:
        refine: ``none`` keeps the dataset's (or pair list's) ground truth; ``icp`` refines it with the accurate
            multi-scale point-to-plane recipe; ``fcgf`` with FCGF's exact recipe (its fixed parameters; the
            ``icp_*`` fields below do not apply to it).
        icp_voxels_m: the voxel grid of each level, coarse to fine.
        icp_max_dist_m: the correspondence distance of each level (as many as ``icp_voxels_m``).
        icp_iterations: the iteration cap of each level.
    """

    refine: str = "none"
    icp_voxels_m: tuple[float, ...] = (0.5, 0.25, 0.1)
    icp_max_dist_m: tuple[float, ...] = (1.5, 0.6, 0.25)
    icp_iterations: int = 100

    def __post_init__(self) -> None:
        if self.refine not in RECIPES:
            raise ConfigError(f"gt.refine must be one of {', '.join(RECIPES)}, got {self.refine!r}")
        if not self.icp_voxels_m or len(self.icp_voxels_m) != len(self.icp_max_dist_m):
            raise ConfigError(f"gt: icp_voxels_m and icp_max_dist_m need one value per level, the same number; "
                              f"got {self.icp_voxels_m} and {self.icp_max_dist_m}")
        if min(self.icp_voxels_m) < 0 or min(self.icp_max_dist_m) <= 0 or self.icp_iterations < 1:
            raise ConfigError(f"gt: icp_voxels_m must be >= 0, icp_max_dist_m > 0, icp_iterations >= 1; got {self}")

    @property
    def active(self) -> bool:
        return self.refine != "none"

    def recipe(self) -> dict:
        """What the cache key and the provenance depend on: the parameters that apply to the recipe."""
        return asdict(self) if self.refine == "icp" else {"refine": self.refine}


def _levels(values: tuple[float, ...]) -> str:
    return "/".join(f"{v:g}" for v in values)


def provenance(p: GtParams, initial: str, cached: bool = True) -> str:
    """The provenance of a refined pair, e.g. ``icp-refined (cached; open3d point-to-plane, ...; init official)``."""
    if p.refine == "fcgf":
        how = (f"FCGF recipe: open3d point-to-point, {FCGF_QUANTIZATION_M * 100:g} cm cells, max_dist "
               f"{FCGF_MAX_DIST_M:g} m, {FCGF_ITERATIONS} iterations, composed M @ D")
    else:
        how = (f"open3d point-to-plane, voxels {_levels(p.icp_voxels_m)} m, max_dist {_levels(p.icp_max_dist_m)} m, "
               f"{p.icp_iterations} iterations per level")
    return f"{REFINED} ({'cached; ' if cached else ''}{how}; init {initial})"


def _cloud(points: np.ndarray, voxel_m: float = 0.0):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return pcd.voxel_down_sample(voxel_m) if voxel_m > 0 else pcd


def _angle_deg(T: np.ndarray) -> float:
    """The rotation angle of T, exact for small angles too (arccos of the trace alone is not, at 1e-7 off)."""
    R = T[:3, :3]
    sine = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return float(np.degrees(np.arctan2(sine, (np.trace(R) - 1) / 2)))


def icp_refine(source: np.ndarray, target: np.ndarray, T_init: np.ndarray, p: GtParams) -> tuple[np.ndarray, dict]:
    """The ``icp`` recipe: refine ``T_init`` (maps ``source`` into the ``target`` frame) level by level with
    point-to-plane ICP (target normals from 30 neighbours within 3 voxels); returns ``(T, info)`` with the
    convergence check and the median point-to-plane residual of the final inliers, metres."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    T = np.asarray(T_init, dtype=np.float64)

    def level(voxel: float, dist: float, start: np.ndarray, iterations: int):
        src, tgt = _cloud(source, voxel), _cloud(target, voxel)
        radius = 3 * voxel if voxel > 0 else 3 * dist
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=iterations)
        result = reg.registration_icp(src, tgt, dist, start, reg.TransformationEstimationPointToPlane(), criteria)
        return np.asarray(result.transformation, dtype=np.float64), result, src, tgt

    for voxel, dist in zip(p.icp_voxels_m, p.icp_max_dist_m):
        T, result, src, tgt = level(voxel, dist, T, p.icp_iterations)
    again, result, src, tgt = level(p.icp_voxels_m[-1], p.icp_max_dist_m[-1], T, p.icp_iterations)
    step = se3.inv(T) @ again
    converged = bool(np.linalg.norm(step[:3, 3]) < CONVERGED_M and _angle_deg(step) < CONVERGED_DEG)
    T = again
    pairs = np.asarray(result.correspondence_set)
    residual = float("nan")
    if len(pairs):
        moved = se3.apply(T, np.asarray(src.points)[pairs[:, 0]])
        normals = np.asarray(tgt.normals)[pairs[:, 1]]
        residual = float(np.median(np.abs(np.sum((moved - np.asarray(tgt.points)[pairs[:, 1]]) * normals, axis=1))))
    return T, {"fitness": float(result.fitness), "inlier_rmse": float(result.inlier_rmse),
               "median_residual_m": residual, "converged": converged,
               "last_step_m": float(np.linalg.norm(step[:3, 3])), "last_step_deg": _angle_deg(step)}


def fcgf_cells(points: np.ndarray, cell_m: float = FCGF_QUANTIZATION_M) -> np.ndarray:
    """One point per ``cell_m`` cell, as FCGF's ``sparse_quantize((xyz - xyz.min(0)) / 0.05)``: the first point of
    each cell in file order (MinkowskiEngine keeps one point of each cell; which one is its own business)."""
    cells = np.floor((points - points.min(axis=0)) / cell_m).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    return points[np.sort(first)]


def fcgf_initial(T: np.ndarray, velo_to_cam: np.ndarray | None) -> np.ndarray:
    """The initial pose as FCGF computes it: the camera-frame relative pose re-expressed with FCGF's fixed
    calibration (``T`` was built with the sequence's own ``velo_to_cam``); unchanged without a calibration."""
    if velo_to_cam is None:
        return np.asarray(T, dtype=np.float64)
    camera = velo_to_cam @ T @ se3.inv(velo_to_cam)
    return se3.inv(FCGF_VELO2CAM) @ camera @ FCGF_VELO2CAM


def fcgf_refine(source: np.ndarray, target: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, dict]:
    """FCGF's recipe on raw scans from its initial pose ``M``: 5 cm cells, point-to-point ICP (0.2 m, 200
    iterations) of the moved source from the identity, composed ``M @ D`` as FCGF does."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    moved = _cloud(se3.apply(M, fcgf_cells(np.asarray(source, dtype=np.float64))))
    fixed = _cloud(fcgf_cells(np.asarray(target, dtype=np.float64)))
    result = reg.registration_icp(moved, fixed, FCGF_MAX_DIST_M, np.eye(4),
                                  reg.TransformationEstimationPointToPoint(),
                                  reg.ICPConvergenceCriteria(max_iteration=FCGF_ITERATIONS))
    D = np.asarray(result.transformation, dtype=np.float64)
    return M @ D, {"fitness": float(result.fitness), "inlier_rmse": float(result.inlier_rmse)}


class RefineCache:
    """One JSON file per refined pair: ``<cache>/gt-icp/v2/ab/<key>.json`` (the transform and the recipe's facts)."""

    def __init__(self, root: Path | None = None, scans: ScanCache | None = None):
        self.root = Path(root) if root else cache_root() / "gt-icp" / f"v{REFINE_VERSION}"
        self.scans = scans or ScanCache()  # for the content hashes of the scans

    def key(self, dataset, entry: PairEntry, p: GtParams) -> str | None:
        """None when the dataset cannot name its scan files (nothing to key the cache on)."""
        paths = [dataset.scan_path(entry.seq, f) for f in (entry.target, entry.source)]
        if any(path is None for path in paths):
            return None
        text = json.dumps({"target": self.scans.content_hash(paths[0]), "source": self.scans.content_hash(paths[1]),
                           "reader": dataset.scan_reader,
                           "init": [float(f"{v:.12g}") for v in se3.to_3x4_row(entry.T)], "recipe": p.recipe()},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def get(self, key: str) -> tuple[np.ndarray, dict] | None:
        try:
            record = json.loads((self.root / key[:2] / f"{key}.json").read_text())
            T = np.asarray(record.pop("T"), dtype=np.float64)
            if T.size == 16 and se3.rigidity_error(T.reshape(4, 4)) < 1e-6:
                return T.reshape(4, 4), record
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            pass
        return None

    def put(self, key: str, T: np.ndarray, record: dict) -> None:
        text = json.dumps({"T": np.asarray(T).reshape(-1).tolist(), **record}, indent=1)
        atomic_write(self.root / key[:2] / f"{key}.json", lambda tmp: tmp.write_text(text))


def refine_pair(dataset, entry: PairEntry, p: GtParams) -> tuple[np.ndarray, dict]:
    """Read the pair's raw scans and refine its ground truth by ``p.refine``'s recipe: ``(T, facts)``."""
    what = f"scan {entry.seq}/{{:06d}}"
    target = dataset.load(entry.seq, entry.target).validate(what.format(entry.target)).points
    source = dataset.load(entry.seq, entry.source).validate(what.format(entry.source)).points
    if p.refine == "fcgf":
        calibration = dataset.velo_to_cam(entry.seq) if hasattr(dataset, "velo_to_cam") else None
        return fcgf_refine(source, target, fcgf_initial(entry.T, calibration))
    return icp_refine(source, target, entry.T, p)


def refine_entries(dataset, entries: list[PairEntry], p: GtParams,
                   progress: Callable[[int, int], None] | None = None,
                   cache: RefineCache | None = None) -> list[PairEntry]:
    """Every entry refined by ``p.refine``'s recipe (entries already ``icp-refined`` are kept as they are), each
    with the recipe's facts in ``info`` (median residual, convergence). Scans are read only for the pairs not in
    the cache."""
    cache = cache or RefineCache()
    out, slipped, unconverged = [], [], []
    for done, entry in enumerate(entries):
        if entry.provenance.startswith(REFINED):
            out.append(entry)
            continue
        key = cache.key(dataset, entry, p)
        hit = cache.get(key) if key else None
        if hit is None:
            T, info = refine_pair(dataset, entry, p)
            if key:
                cache.put(key, T, {"pair": pair_id(entry.seq, entry.target, entry.source), "recipe": p.recipe(),
                                   "init": entry.T.reshape(-1).tolist(), **info})
        else:
            T, record = hit
            info = {k: v for k, v in record.items() if k not in ("pair", "recipe", "init")}
        change = se3.inv(entry.T) @ T
        if np.linalg.norm(change[:3, 3]) > 1.0 or _angle_deg(change) > 5.0:
            slipped.append(pair_id(entry.seq, entry.target, entry.source))
        if info.get("converged") is False:
            unconverged.append(pair_id(entry.seq, entry.target, entry.source))
        out.append(replace(entry, T=T, provenance=provenance(p, entry.provenance, cached=key is not None),
                           info={**entry.info, "gt": {"refine": p.refine, **info}}))
        if progress is not None:
            progress(done + 1, len(entries))
    if slipped:
        warnings.warn(f"ICP moved {len(slipped)} pair(s) more than 1 m or 5 deg from their initial ground truth "
                      f"(check them): {', '.join(slipped[:5])}{' ...' if len(slipped) > 5 else ''}",
                      DataWarning, stacklevel=2)
    if unconverged:
        warnings.warn(f"ground-truth ICP did not converge on {len(unconverged)} pair(s) (its finest level run again "
                      f"moved them by {CONVERGED_M * 1000:g} mm or {CONVERGED_DEG:g} deg or more): "
                      f"{', '.join(unconverged[:5])}{' ...' if len(unconverged) > 5 else ''}", DataWarning,
                      stacklevel=2)
    return out
