"""The sweep's engines, side by side in one script.

1. A 2-method x 3-severity grid on `sim` (icp-p2l and gicp, Gaussian sigma 0.05 / 0.1 / 0.25 m on both clouds,
   --pairs a cell): the local engine with 2 workers against Ray with 2 CPUs (target: Ray >= 0.9 of the pool's
   throughput), and Ray with 1 CPU (scaling ratio). Ray's instance is started before the clock starts, as on a
   cluster (`ray start` once, then sweeps); its start-up is reported apart. The local engine's figure is the mean
   of one run before and one after the Ray runs, so that drifting machine load hits both sides alike.
2. Ray's per-task overhead: a no-op method (identity) on tiny clouds, Ray with 1 CPU against the same pairs
   evaluated in this process, on grids of 300 and 1200 pairs: the growth of the difference per pair is the
   per-task cost, what is left at zero pairs the sweep's fixed cost (the actor's process start, the cell's set-up
   and summary). The per-task cost includes the driver's own cost of a pair (part 3: the store's commit), which
   every engine pays; the rest is Ray's (submit, the actor call, fetch).
3. The driver's own cost per pair (store write, bookkeeping, summaries) on a 10,000-pair grid of the no-op method
   (100 cells x 100 pairs), fed by an engine that answers instantly, as a cluster of unlimited size would;
   with the store's size and the driver's memory per pair.

    python benchmarks/bench_sweep.py [--pairs 40] [--skip-ray | --only-overhead]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # a private Ray instance on the loopback only
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from regbench.engine.local import LocalEngine  # noqa: E402
from regbench.sweep.driver import run_sweep  # noqa: E402
from regbench.sweep.grid import read_sweep  # noqa: E402

GRID = """
limit = {pairs}
splits = [{{ name = "sim", set = {{ frames = {frames} }} }}]
methods = ["icp-p2l", "gicp"]
[perturb.gaussian]
sigma = [0.05, 0.1, 0.25]
on = "both"
"""


def _timed_sweep(path: Path, out: Path, engine) -> tuple[float, int]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    outcomes = run_sweep(read_sweep(path, out=out), engine)
    wall = time.perf_counter() - start
    assert all(o.state == "done" for o in outcomes), [o.error for o in outcomes]
    return wall, sum(o.new_pairs for o in outcomes)


def _ray_start(cpus: int) -> float:
    import ray

    start = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, object_store_memory=200 * 2**20, log_to_driver=False,
             configure_logging=False)
    return time.perf_counter() - start


def engines(tmp: Path, pairs: int) -> dict:
    import ray

    from regbench.engine.ray_engine import RayEngine
    from regbench.split import Split

    Split("sim", {"frames": str(pairs + 1)}).dataset.prepare()  # simulate once, outside every measurement
    grid = tmp / "grid.toml"
    grid.write_text(GRID.format(pairs=pairs, frames=pairs + 1))
    local_a = _timed_sweep(grid, tmp / "local", LocalEngine(2))
    print(f"local engine, 2 workers: {local_a}", file=sys.stderr, flush=True)
    init_2 = _ray_start(2)
    ray_2 = _timed_sweep(grid, tmp / "ray2", RayEngine())
    print(f"ray, 2 CPUs: {ray_2} (instance start {init_2:.1f} s)", file=sys.stderr, flush=True)
    ray.shutdown()
    init_1 = _ray_start(1)
    ray_1 = _timed_sweep(grid, tmp / "ray1", RayEngine())
    print(f"ray, 1 CPU: {ray_1}", file=sys.stderr, flush=True)
    noop = _noop_overhead(tmp)
    print(f"no-op: {noop}", file=sys.stderr, flush=True)
    ray.shutdown()
    local_b = _timed_sweep(grid, tmp / "local", LocalEngine(2))
    n = local_a[1]
    local = n / ((local_a[0] + local_b[0]) / 2)
    return {
        "grid_pairs": n, "local_2_workers_pairs_per_s": local,
        "local_walls_s": [local_a[0], local_b[0]],
        "ray_2_cpus_pairs_per_s": n / ray_2[0], "ray_1_cpu_pairs_per_s": n / ray_1[0],
        "ray_2_vs_local_2": (n / ray_2[0]) / local, "ray_scaling_2_vs_1": ray_1[0] / ray_2[0],
        "ray_instance_start_s": [init_2, init_1], **noop,
    }


def _tiny_grid(tmp: Path, cells: int, pairs: int) -> Path:
    """``cells`` cells (seeds) of ``pairs`` pairs of the no-op method on a small KITTI-layout sequence."""
    from conftest import write_kitti, write_split

    root = tmp / f"tiny-{pairs}"
    if not root.exists():
        write_kitti(root, frames=pairs + 1)
    split = write_split(tmp / f"tiny-{pairs}.toml")
    path = tmp / f"noop-{cells}x{pairs}.toml"
    path.write_text(f'data_root = "{root}"\nsplits = ["{split}"]\nmethods = ["identity"]\n'
                    f'seeds = {list(range(cells))}\n')
    return path


def _noop_overhead(tmp: Path, sizes: tuple[int, int] = (300, 1200)) -> dict:
    """Ray (1 CPU) against this process on the same no-op pairs, at two grid sizes: the growth of the difference
    per pair is Ray's per-task cost (with the driver's store write, which every engine pays); what is left at
    zero pairs is the sweep's fixed cost on Ray (its actor's process start, the cell's set-up and summary)."""
    from regbench.engine.ray_engine import RayEngine
    from regbench.engine.worker import PairEvaluator
    from regbench.sweep.driver import plan_cells

    walls, inprocs = [], []
    for pairs in sizes:
        path = _tiny_grid(tmp, 1, pairs)
        _timed_sweep(path, tmp / "noop-warm", RayEngine())  # the page cache holds the scans
        wall, n = _timed_sweep(path, tmp / "noop-ray", RayEngine())
        [(cell, plan)] = plan_cells(read_sweep(path))
        evaluator = PairEvaluator(cell.opts.recipe)
        specs = plan.split.pairs()
        start = time.perf_counter()
        for spec in specs:
            evaluator.evaluate(spec)
        walls.append(wall)
        inprocs.append(time.perf_counter() - start)
    (a, b), (ia, ib) = walls, inprocs
    per_task = ((b - a) - (ib - ia)) / (sizes[1] - sizes[0])
    return {"noop_pairs": list(sizes), "noop_ray_1_cpu_s": walls, "noop_in_process_s": inprocs,
            "ray_overhead_ms_per_task": per_task * 1000,
            "ray_sweep_fixed_cost_s": (a - ia) - per_task * sizes[0],
            "ray_overhead_ms_per_pair_incl_fixed_at_300": (a - ia) / sizes[0] * 1000}


class InstantEngine:
    """An engine whose workers answer at once: what is left is the driver's own cost."""

    name = "instant"

    def __init__(self, result):
        self.result = result

    def start(self) -> None: ...
    def close(self) -> None: ...

    def run(self, folders):
        for folder in folders:
            yield "start", folder, None
            for spec in folder.todo:
                yield "row", folder, replace(self.result, pair_id=spec.pair_id, idx=spec.index)


def driver_cost(tmp: Path, cells: int = 100, pairs: int = 100) -> dict:
    from regbench.engine.worker import PairEvaluator
    from regbench.sweep.driver import plan_cells

    path = _tiny_grid(tmp, cells, pairs)
    cell, plan = plan_cells(read_sweep(path))[0]
    result = PairEvaluator(cell.opts.recipe).evaluate(plan.split.pairs()[0])  # a real result, reused
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out = tmp / "driver"
    shutil.rmtree(out, ignore_errors=True)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    outcomes = run_sweep(read_sweep(path, out=out), InstantEngine(result))
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    n = sum(o.new_pairs for o in outcomes)
    rss_growth_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before
    store_bytes = sum(f.stat().st_size for f in out.glob("*/results.sqlite"))
    csv_bytes = sum(f.stat().st_size for f in out.glob("*/pairs.csv"))
    return {"driver_pairs": n, "driver_cells": len(outcomes), "driver_ms_per_pair_wall": wall / n * 1000,
            "driver_ms_per_pair_cpu": cpu / n * 1000, "driver_pairs_per_s": n / wall,
            "store_bytes_per_pair": store_bytes / n, "pairs_csv_bytes_per_pair": csv_bytes / n,
            "driver_peak_rss_growth_bytes_per_pair": rss_growth_kb * 1024 / n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--skip-ray", action="store_true", help="Only the driver's cost (no Ray needed).")
    parser.add_argument("--only-overhead", action="store_true", help="Only Ray's per-task overhead (part 2).")
    args = parser.parse_args()
    os.environ.setdefault("REGBENCH_CACHE", str(Path(tempfile.gettempdir()) / "regbench-bench-cache"))
    tmp = Path(tempfile.mkdtemp(prefix="regbench-bench-sweep-"))
    report = {"pairs_per_cell": args.pairs, "cpus": os.cpu_count(), "load_before": os.getloadavg()}
    try:
        if args.only_overhead:
            import ray

            _ray_start(1)
            report.update(_noop_overhead(tmp))
            ray.shutdown()
            print(json.dumps(report, indent=2))
            return
        report.update(driver_cost(tmp))
        print(json.dumps(report), file=sys.stderr, flush=True)  # each part as soon as it is measured
        if not args.skip_ray:
            report.update(engines(tmp, args.pairs))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report["load_after"] = os.getloadavg()
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
