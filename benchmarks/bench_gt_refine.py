"""Ground-truth refinement: accuracy of each recipe against the shared reference, and its cost.

    .venv/bin/python benchmarks/bench_gt_refine.py [--kitti ../shared/data/kitti] [--pairs 20]

On the real scans of the shared KITTI slice (sequence 00, frames 0-5; the only real scans at hand) every recipe
refines the official pose of the 15 pairs (i, j), i < j, and its result is compared with
``reference/00_icp_refined_0-5.txt`` (a reference that GICP, VGICP and point-to-plane ICP, each started from the
identity, agree with to better than 1 cm): translation distance and rotation angle, median and max. Recipes:

- ``icp``: the default (multi-scale point-to-plane, regbench.datasets.refine.icp_refine);
- ``fcgf``: FCGF's exact recipe (``-s gt.refine=fcgf``);
- ``legacy``: regbench's previous default (point-to-point, 0.3 m voxels, 0.2 m, 200 iterations, ``D @ M``),
  computed here for comparison only.

Timing: ``--pairs`` directed pairs (the 15 above, then their reverses: 20 by default) refined cold through
``refine_entries`` with an empty cache, then again from the cache; and the kitti-10m pair list (555 pairs of
08-10) from poses alone. Single-threaded (OMP_NUM_THREADS=1 unless set).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from regbench import se3  # noqa: E402
from regbench.datasets import refine  # noqa: E402
from regbench.datasets.kitti import KittiDataset, KittiParams  # noqa: E402
from regbench.datasets.pairlist import PairEntry  # noqa: E402
from regbench.datasets.refine import GtParams, RefineCache  # noqa: E402
from regbench.datasets.scan_cache import ScanCache  # noqa: E402
from regbench.errors import DataWarning  # noqa: E402
from regbench.split import Split  # noqa: E402


def reference(kitti: Path) -> dict[tuple[int, int], np.ndarray]:
    out = {}
    for line in (kitti / "reference" / "00_icp_refined_0-5.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            f = line.split()
            out[(int(f[0]), int(f[1]))] = se3.from_3x4_row([float(v) for v in f[2:14]])
    return out


def legacy(source: np.ndarray, target: np.ndarray, T_init: np.ndarray) -> np.ndarray:
    """regbench's previous default: Open3D point-to-point on 0.3 m voxels, 0.2 m, 200 iterations, D @ M."""
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(points):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64))).voxel_down_sample(0.3)

    result = reg.registration_icp(cloud(se3.apply(T_init, source)), cloud(target), 0.2, np.eye(4),
                                  reg.TransformationEstimationPointToPoint(),
                                  reg.ICPConvergenceCriteria(max_iteration=200))
    return np.asarray(result.transformation) @ T_init


def angle_deg(T: np.ndarray) -> float:
    R = T[:3, :3]
    sine = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return float(np.degrees(np.arctan2(sine, (np.trace(R) - 1) / 2)))


def accuracy(kitti: Path) -> None:
    ds = KittiDataset(KittiParams(sequences=("00",)), data_root=kitti)
    poses = ds.poses("00")
    scans = {k: ds.load("00", k).points for k in ds.frame_ids("00")}
    ref = reference(kitti)
    print(f"refined ground truth vs the shared reference, {len(ref)} pairs of KITTI 00 frames 0-5:")
    print(f"  {'recipe':<8} {'dt median':>10} {'dt max':>9} {'dR median':>10} {'dR max':>9} {'time/pair':>10}")
    for name in ("official", "icp", "fcgf", "legacy"):
        dt, dr, seconds = [], [], []
        for (i, j), T_ref in sorted(ref.items()):
            T0 = se3.inv(poses[i]) @ poses[j]
            start = time.perf_counter()
            if name == "official":
                T = T0
            elif name == "legacy":
                T = legacy(scans[j], scans[i], T0)
            else:
                T, _ = refine.refine_pair(ds, PairEntry("00", i, j, T0), GtParams(refine=name))
            seconds.append(time.perf_counter() - start)
            dt.append(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
            dr.append(angle_deg(se3.inv(T_ref) @ T))
        print(f"  {name:<8} {100 * np.median(dt):7.2f} cm {100 * np.max(dt):6.2f} cm {np.median(dr):7.4f} deg "
              f"{np.max(dr):6.4f} deg {statistics.mean(seconds):8.2f} s", flush=True)


def timing(kitti: Path, n_pairs: int) -> None:
    ds = KittiDataset(KittiParams(sequences=("00",)), data_root=kitti)
    poses = ds.poses("00")
    forward = [(i, j) for i in range(6) for j in range(i + 1, 6)]
    directed = (forward + [(j, i) for i, j in forward])[:n_pairs]
    entries = [PairEntry("00", i, j, se3.inv(poses[i]) @ poses[j]) for i, j in directed]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("icp", "fcgf"):
            cache = RefineCache(Path(tmp) / name, ScanCache(Path(tmp) / "scans"))
            start = time.perf_counter()
            refine.refine_entries(ds, entries, GtParams(refine=name), cache=cache)
            cold = time.perf_counter() - start
            start = time.perf_counter()
            refine.refine_entries(ds, entries, GtParams(refine=name), cache=cache)
            warm = time.perf_counter() - start
            print(f"refining {len(entries)} pairs ({name}): {cold:.1f} s cold ({cold / len(entries):.2f} s/pair), "
                  f"{warm * 1e3:.0f} ms from the cache", flush=True)
        root = Path(tmp) / "poses"
        (root / "poses").mkdir(parents=True)
        for seq in ("08", "09", "10"):
            (root / "poses" / f"{seq}.txt").symlink_to(kitti / "poses" / f"{seq}.txt")
            (root / "sequences" / seq).mkdir(parents=True)
            (root / "sequences" / seq / "calib.txt").symlink_to(kitti / "sequences" / "00" / "calib.txt")
        samples = []
        for _ in range(5):
            start = time.perf_counter()
            pairs = Split("kitti-10m", {"gt.refine": "none"}, data_root=root, poses_only=True).pairs()
            samples.append(time.perf_counter() - start)
        print(f"kitti-10m pair list from poses ({len(pairs)} pairs): median {statistics.median(samples) * 1e3:.0f} ms "
              f"(min {min(samples) * 1e3:.0f} ms, 5 runs)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti")
    parser.add_argument("--pairs", type=int, default=20)
    args = parser.parse_args()
    warnings.simplefilter("ignore", DataWarning)
    accuracy(args.kitti)
    timing(args.kitti, args.pairs)


if __name__ == "__main__":
    main()
