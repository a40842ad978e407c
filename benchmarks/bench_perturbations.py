"""Cost of every perturbation on one ~120k-point LiDAR scan (targets: noise and SE(3) < 20 ms, weather < 200 ms).

    .venv/bin/python benchmarks/bench_perturbations.py [--scan FILE.bin] [--repeats 9]

Uses the first scan of the shared KITTI slice (../shared/data/kitti) when it is there, else a synthetic 64-beam
sweep of 120k points. Pointwise perturbations act on the source only, so each figure is the cost of one scan;
``se3`` acts on the pair (same-scan: splits one scan in two; compose: moves the source). Median and best of the
timed repeats, after one warm-up call, with one native thread.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# One native thread, as a worker runs with --threads 1 (regbench.engine.worker.limit_threads), set before numpy loads its
# BLAS: otherwise a small matrix product wakes a thread pool that fights other processes for the cores.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402 - after the thread limits

from regbench.core import Cloud, Pair  # noqa: E402
from regbench.perturbations.base import build  # noqa: E402

KITTI_SCAN = Path(__file__).resolve().parents[2] / "shared/data/kitti/sequences/00/velodyne/000000.bin"
CASES = [  # (spec label, name, params, target ms)
    ("gaussian", "gaussian", {}, 20),
    ("se3 same-scan", "se3", {"mode": "same-scan"}, 20),
    ("se3 compose", "se3", {"mode": "compose"}, 20),
    ("rain rate=10", "rain", {"rate": "10"}, 200),
    ("rain rate=50", "rain", {"rate": "50"}, 200),
    ("snow rate=1", "snow", {"rate": "1"}, 200),
    ("snow rate=2.5", "snow", {"rate": "2.5"}, 200),
    ("fog visibility=100", "fog", {"visibility": "100"}, 200),
    ("fog visibility=1000", "fog", {"visibility": "1000"}, 200),
    ("outliers fraction=0.05", "outliers", {}, None),
    ("dropout points", "dropout", {}, None),
    ("dropout beams", "dropout", {"mode": "beams"}, None),
    ("dropout sectors=4", "dropout", {"mode": "sectors", "sectors": "4", "fraction": "0.2"}, None),
    ("subsample points=1024", "subsample", {}, None),
    ("subsample voxel_m=0.3", "subsample", {"points": "0", "voxel_m": "0.3"}, None),
    ("crop fov_deg=180", "crop", {}, None),
]


def load_scan(path: Path | None) -> tuple[Cloud, str]:
    path = path or (KITTI_SCAN if KITTI_SCAN.is_file() else None)
    if path is not None:
        data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
        return Cloud(data[:, :3], {"intensity": data[:, 3].copy()}), str(path)
    rng = np.random.default_rng(0)
    el, az = np.meshgrid(np.radians(np.linspace(-24.9, 2.0, 64)), np.linspace(0, 2 * np.pi, 1875, endpoint=False))
    direction = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    ground = np.where(direction[:, 2] < 0, 1.73 / np.maximum(-direction[:, 2], 1e-9), np.inf)
    ranges = np.minimum(ground, rng.uniform(5, 80, len(direction)))
    return Cloud(direction * ranges[:, None], {"intensity": rng.uniform(0, 1, len(direction)).astype(np.float32)}), \
        "synthetic 64 x 1875 sweep"


def time_case(name: str, params: dict[str, str], pair: Pair, repeats: int) -> tuple[float, float]:
    if name != "se3":
        params = {**params, "on": "source"}
    perturbation = build(name, params)
    perturbation.apply(pair, np.random.default_rng(0))
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        perturbation.apply(pair, np.random.default_rng(k + 1))
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times)), 1e3 * float(np.min(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scan", type=Path, default=None, help="a KITTI-layout .bin scan (x, y, z, intensity)")
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    cloud, origin = load_scan(args.scan)
    pair = Pair("bench", cloud, Cloud(cloud.points.copy(), dict(cloud.attrs)), np.eye(4))
    print(f"scan: {origin} ({len(cloud)} points); {args.repeats} timed repeats")
    print(f"{'perturbation':<26}{'median ms':>10}{'best ms':>10}{'target ms':>11}  ok")
    for label, name, params, target in CASES:
        median, best = time_case(name, params, pair, args.repeats)
        verdict = "" if target is None else ("yes" if median < target else "NO")
        print(f"{label:<26}{median:>10.1f}{best:>10.1f}{target if target else '-':>11}  {verdict}")


if __name__ == "__main__":
    main()
