"""How fast does the simulator fill its cache? Target: a 100-frame sequence in under 30 s on 2 cores.

    python benchmarks/bench_sim.py [--frames 100] [--profile]

Generates one default sequence (64 beams, 0.17 degree steps, moving agents) into a temporary
REGBENCH_CACHE, end to end through ``SimDataset.prepare`` (files included), and prints frames per second,
points per scan and the total time; ``--profile`` adds the top functions by cumulative time.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import tempfile
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--profile", action="store_true", help="print the 15 costliest functions")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as cache:
        os.environ["REGBENCH_CACHE"] = cache
        start = time.perf_counter()
        from regbench.datasets.sim import SimDataset, SimParams  # the import is part of a cold start
        from regbench.datasets.sim.generate import DONE, build_world

        params = SimParams(frames=args.frames)
        t0 = time.perf_counter()
        world = build_world(params, 0)
        build_s = time.perf_counter() - t0
        data = SimDataset(params)
        profiler = cProfile.Profile() if args.profile else None
        t0 = time.perf_counter()
        if profiler:
            profiler.enable()
        data.prepare()
        if profiler:
            profiler.disable()
        total_s = time.perf_counter() - t0
        manifest = json.loads((data.root / "sequences" / "00" / DONE).read_text())
        points = manifest["points"]
        cached_s = time.perf_counter()
        data.load("00", 0)
        load_ms = (time.perf_counter() - cached_s) * 1e3

    print(f"cpu cores            {os.cpu_count()}")
    print(f"rays per scan        {manifest['rays_per_scan']} ({params.beams} beams x {params.azimuth_step_deg} deg)")
    print(f"static triangles     {manifest['static_triangles']}  moving agents {len(world.scene.agents)}")
    print(f"scene + route build  {build_s:.2f} s")
    print(f"points per scan      mean {sum(points) / len(points):.0f}  min {min(points)}  max {max(points)}")
    print(f"frames per second    {args.frames / total_s:.1f}")
    print(f"{args.frames} frames           {total_s:.1f} s (target < 30 s for 100); "
          f"{time.perf_counter() - start:.1f} s with imports")
    print(f"load one cached scan {load_ms:.1f} ms")
    if profiler:
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(15)


if __name__ == "__main__":
    main()
