"""Ground truth refined by ICP, as the KITTI registration protocol does it (FCGF, Predator, GeoTransformer).

The official KITTI poses are visibly wrong on some frames (../shared/data/README.md), so the 10 m protocol
refines each pair's ground truth with Open3D point-to-point ICP (0.2 m, 200 iterations) started from the
official pose. FCGF moves the source by the official pose M, runs ICP from the identity to get a correction D
(estimated in the target frame), and then composes ``M @ D``: the correction on the wrong side, which only
looks right while M is nearly the identity. The right composition is ``D @ M``, used here. (FCGF also starts
from a hard-coded velo -> cam calibration for every sequence; the initial pose here uses each sequence's Tr.)

Each refined pair is computed once and cached under ``<cache>/gt-icp/`` by the content of both scans, the
initial transform and the ICP parameters, as a small JSON file written atomically; the pair's provenance says
it was refined and how.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from .. import se3
from ..errors import ConfigError, DataWarning
from .pairlist import PairEntry
from .protocols import pair_id
from .roots import cache_root
from .scan_cache import ScanCache, ScanParams, atomic_write, load_prepared

REFINE_VERSION = 1
REFINED = "icp-refined"


@dataclass(frozen=True)
class GtParams:
    """Ground truth of the pairs (``-s gt.refine=icp``, or ``-s gt_refine=icp``).

    Attributes:
        refine: ``none`` keeps the dataset's (or pair list's) ground truth; ``icp`` refines it with point-to-point
            ICP started from it (the KITTI 10 m protocol).
        icp_max_dist_m: ICP correspondence distance.
        icp_iterations: ICP iteration cap.
        icp_voxel_m: voxel grid applied to both raw scans before ICP (0 = the raw scans).
    """

    refine: Literal["none", "icp"] = "none"
    icp_max_dist_m: float = 0.2
    icp_iterations: int = 200
    icp_voxel_m: float = 0.3

    def __post_init__(self) -> None:
        if self.refine not in ("none", "icp"):
            raise ConfigError(f"gt.refine must be 'none' or 'icp', got {self.refine!r}")
        if self.icp_max_dist_m <= 0 or self.icp_iterations < 1 or self.icp_voxel_m < 0:
            raise ConfigError(f"gt: icp_max_dist_m must be > 0, icp_iterations >= 1, icp_voxel_m >= 0; got {self}")


def provenance(p: GtParams, initial: str, cached: bool = True) -> str:
    """The provenance of a refined pair, e.g. ``icp-refined (cached; open3d point-to-point, ...; init official)``."""
    how = (f"open3d point-to-point, max_dist {p.icp_max_dist_m:g} m, {p.icp_iterations} iterations, "
           f"voxel {p.icp_voxel_m:g} m")
    return f"{REFINED} ({'cached; ' if cached else ''}{how}; init {initial})"


def icp_refine(source: np.ndarray, target: np.ndarray, T_init: np.ndarray, p: GtParams) -> tuple[np.ndarray, dict]:
    """Refine ``T_init`` (maps ``source`` into the ``target`` frame): ICP of the moved source onto the target from
    the identity gives a correction D in the target frame; the refined transform is ``D @ T_init``."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    moved = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(se3.apply(T_init, source.astype(np.float64))))
    fixed = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target.astype(np.float64)))
    result = reg.registration_icp(moved, fixed, p.icp_max_dist_m, np.eye(4),
                                  reg.TransformationEstimationPointToPoint(),
                                  reg.ICPConvergenceCriteria(max_iteration=p.icp_iterations))
    correction = np.asarray(result.transformation, dtype=np.float64)
    return correction @ T_init, {"fitness": float(result.fitness), "inlier_rmse": float(result.inlier_rmse)}


class RefineCache:
    """One JSON file per refined pair: ``<cache>/gt-icp/v1/ab/<key>.json``."""

    def __init__(self, root: Path | None = None, scans: ScanCache | None = None):
        self.root = Path(root) if root else cache_root() / "gt-icp" / f"v{REFINE_VERSION}"
        self.scans = scans or ScanCache()

    def key(self, dataset, entry: PairEntry, p: GtParams) -> str | None:
        """None when the dataset cannot name its scan files (nothing to key the cache on)."""
        paths = [dataset.scan_path(entry.seq, f) for f in (entry.target, entry.source)]
        if any(path is None for path in paths):
            return None
        text = json.dumps({"target": self.scans.content_hash(paths[0]), "source": self.scans.content_hash(paths[1]),
                           "reader": dataset.scan_reader,
                           "init": [float(f"{v:.12g}") for v in se3.to_3x4_row(entry.T)], "params": asdict(p)},
                          sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def get(self, key: str) -> np.ndarray | None:
        try:
            T = np.asarray(json.loads((self.root / key[:2] / f"{key}.json").read_text())["T"], dtype=np.float64)
            return T.reshape(4, 4) if T.size == 16 and se3.rigidity_error(T.reshape(4, 4)) < 1e-6 else None
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def put(self, key: str, T: np.ndarray, record: dict) -> None:
        text = json.dumps({"T": np.asarray(T).reshape(-1).tolist(), **record}, indent=1)
        atomic_write(self.root / key[:2] / f"{key}.json", lambda tmp: tmp.write_text(text))


def refine_entries(dataset, entries: list[PairEntry], p: GtParams,
                   progress: Callable[[int, int], None] | None = None,
                   cache: RefineCache | None = None) -> list[PairEntry]:
    """Every entry refined by ICP (entries already ``icp-refined`` are kept as they are). Scans are read only
    for the pairs not in the cache."""
    cache = cache or RefineCache()
    scan_params = ScanParams(voxel_m=p.icp_voxel_m)
    out, slipped = [], []
    for done, entry in enumerate(entries):
        if entry.provenance.startswith(REFINED):
            out.append(entry)
            continue
        key = cache.key(dataset, entry, p)
        T = cache.get(key) if key else None
        if T is None:
            target = load_prepared(dataset, entry.seq, entry.target, scan_params, cache.scans)
            source = load_prepared(dataset, entry.seq, entry.source, scan_params, cache.scans)
            T, info = icp_refine(source.points, target.points, entry.T, p)
            if key:
                cache.put(key, T, {"pair": pair_id(entry.seq, entry.target, entry.source), "params": asdict(p),
                                   "init": entry.T.reshape(-1).tolist(), **info})
        change = se3.inv(entry.T) @ T
        angle = np.degrees(np.arccos(np.clip((np.trace(change[:3, :3]) - 1) / 2, -1, 1)))
        if np.linalg.norm(change[:3, 3]) > 1.0 or angle > 5.0:
            slipped.append(pair_id(entry.seq, entry.target, entry.source))
        out.append(replace(entry, T=T, provenance=provenance(p, entry.provenance, cached=key is not None)))
        if progress is not None:
            progress(done + 1, len(entries))
    if slipped:
        warnings.warn(f"ICP moved {len(slipped)} pair(s) more than 1 m or 5 deg from their initial ground truth "
                      f"(check them): {', '.join(slipped[:5])}{' ...' if len(slipped) > 5 else ''}",
                      DataWarning, stacklevel=2)
    return out
