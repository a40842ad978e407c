"""Harness overhead and throughput.

1. Overhead: per-pair time of `regbench run --method icp-p2l --workers 1` against a bare loop of the same Open3D
   calls (same scans, same thread count, same process start-up: both are fresh Python processes). Target <= 1.05.
   Two figures: whole command (start-up included) and steady state (time between the first and the last stored
   pair, from the store's own timestamps, against the bare loop's loop time).
2. Throughput: `--workers 2 --threads 1` against `--workers 1 --threads 1` (whole command; medians of --repeats;
   target >= 1.8), and what it is made of: each side's steady state (time between stored pairs) and fixed cost
   (the rest of the command: start-up, the first pair's wait, the tail, the summary, the exit). Beside it, the
   machine's own steady-state scaling, which bounds the pool's: the bare loop's loop time over all the pairs
   against that of two bare loops run at once over half the pairs each (the even, the odd), one per CPU (the
   slower of the two).
3. `regbench --help` wall time.

The regbench package the commands import is compiled to bytecode first (``--no-compile``: left as it is), as an
installed package is: where ``PYTHONDONTWRITEBYTECODE`` is set (this project's development machine sets it) a
checkout is otherwise compiled again by every process, the fork server's included (~0.15 s of CPU on its imports).

    python benchmarks/bench_harness.py [--pairs 40] [--repeats 3] [--no-compile]
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REGBENCH = [sys.executable, "-m", "regbench.cli"]

BARE_LOOP = r"""
import sys, time
import numpy as np
import open3d as o3d
from regbench.split import Split
threads, pairs = int(sys.argv[1]), int(sys.argv[2])
first, step = map(int, sys.argv[4].split(":")) if len(sys.argv) > 4 else (0, 1)  # every step-th pair from first
if len(sys.argv) > 5:  # held to one CPU, as a pool's single-threaded worker is
    import os
    os.sched_setaffinity(0, {int(sys.argv[5])})
o3d.utility.set_max_threads(threads)
split = Split("sim", {"frames": sys.argv[3]})
specs = split.pairs()[:pairs][first::step]
reg = o3d.pipelines.registration
start = time.perf_counter()
for spec in specs:
    seq = split.dataset
    source = seq.load(spec.seq, spec.source_frame).points
    target = seq.load(spec.seq, spec.target_frame).points
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source.astype(np.float64))).voxel_down_sample(0.3)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target.astype(np.float64))).voxel_down_sample(0.3)
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
    tgt.orient_normals_towards_camera_location(np.zeros(3))
    result = reg.registration_icp(src, tgt, 1.0, np.eye(4), reg.TransformationEstimationPointToPlane(),
                                  reg.ICPConvergenceCriteria(1e-6, 1e-6, 50))
print("LOOP", time.perf_counter() - start)
"""


def _timed(cmd: list[str], env: dict) -> tuple[float, str]:
    start = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return time.perf_counter() - start, out.stdout + out.stderr


def _two_bare_loops(pairs: int, frames: str, env: dict) -> float:
    """Two bare loops run at once, over the even and the odd pairs (halves of equal cost, as a pool's dynamic
    dispatch gives), each held to one CPU (where the machine has two), as a pool's single-threaded workers are:
    the slower one's loop time."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    procs = []
    for k in range(2):
        pin = [str(cpus[k])] if len(cpus) >= 2 else []
        procs.append(subprocess.Popen([sys.executable, "-c", BARE_LOOP, "1", str(pairs), frames, f"{k}:2", *pin],
                                      env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    loops = []
    for proc in procs:
        out, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"the bare loop failed: {err}")
        loops.append(float(out.split("LOOP")[1].split()[0]))
    return max(loops)


def _steady_state(run_dir: Path) -> float:
    with sqlite3.connect(run_dir / "results.sqlite") as db:
        stamps = sorted(r[0] for r in db.execute("SELECT finished_at FROM pairs"))
    return (stamps[-1] - stamps[0]) / (len(stamps) - 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-compile", action="store_true", help="leave regbench's bytecode as it is")
    args = parser.parse_args()
    frames = str(args.pairs + 1)
    env = dict(os.environ)
    env.setdefault("REGBENCH_CACHE", str(Path(tempfile.gettempdir()) / "regbench-bench-cache"))
    tmp = Path(tempfile.mkdtemp(prefix="regbench-bench-"))
    package = subprocess.run([sys.executable, "-c", "import regbench; print(regbench.__path__[0])"], env=env,
                             capture_output=True, text=True, check=True).stdout.strip()
    if not args.no_compile:
        compileall.compile_dir(package, quiet=1)

    # Generate the sequence once, outside every measurement.
    subprocess.run(REGBENCH + ["run", "--method", "identity", "--split", "sim", "-s", f"frames={frames}",
                               "--out", str(tmp / "warm")], env=env, check=True, capture_output=True)

    harness, harness_steady, bare, bare_loop = [], [], [], []
    for k in range(args.repeats):  # interleaved, so drifts in machine load hit both sides alike
        out = tmp / f"h{k}"
        wall, _ = _timed(REGBENCH + ["run", "--method", "icp-p2l", "--split", "sim", "-s", f"frames={frames}",
                                     "--workers", "1", "--threads", str(args.threads), "--out", str(out)], env)
        harness.append(wall / args.pairs)
        harness_steady.append(_steady_state(out))
        wall, text = _timed([sys.executable, "-c", BARE_LOOP, str(args.threads), str(args.pairs), frames], env)
        bare.append(wall / args.pairs)
        bare_loop.append(float(text.split("LOOP")[1].split()[0]) / args.pairs)

    walls: dict[int, list[float]] = {1: [], 2: []}
    steady: dict[int, list[float]] = {1: [], 2: []}
    machine: list[float] = []  # the bare loops' steady-state 2-vs-1 ratio, once per repeat
    for k in range(args.repeats):  # interleaved, as above
        text = _timed([sys.executable, "-c", BARE_LOOP, "1", str(args.pairs), frames], env)[1]
        machine.append(float(text.split("LOOP")[1].split()[0]) / _two_bare_loops(args.pairs, frames, env))
        for workers in (1, 2):
            out = tmp / f"w{workers}-{k}"
            wall, _ = _timed(REGBENCH + ["run", "--method", "icp-p2l", "--split", "sim", "-s", f"frames={frames}",
                                         "--workers", str(workers), "--threads", "1", "--out", str(out)], env)
            walls[workers].append(wall)
            steady[workers].append(_steady_state(out))
    throughput = {workers: args.pairs / statistics.median(w) for workers, w in walls.items()}

    helps = [_timed(REGBENCH + ["--help"], env)[0] for _ in range(5)]
    med = statistics.median
    report = {
        "pairs": args.pairs, "threads": args.threads, "repeats": args.repeats, "package": package,
        "bytecode_compiled": not args.no_compile,
        "harness_s_per_pair": med(harness), "bare_s_per_pair": med(bare),
        "overhead_ratio_whole_command": med(harness) / med(bare),
        "harness_steady_s_per_pair": med(harness_steady), "bare_loop_s_per_pair": med(bare_loop),
        "overhead_ratio_steady_state": med(harness_steady) / med(bare_loop),
        "pairs_per_s_workers1": throughput[1], "pairs_per_s_workers2": throughput[2],
        "throughput_ratio_2_vs_1": throughput[2] / throughput[1],
        # what the ratio is made of: the time between stored pairs once running, and the rest of the command
        # (interpreter, imports, worker start-up, the first pair's wait, the last pairs' tail, summary, exit)
        "steady_s_per_pair_workers1": med(steady[1]), "steady_s_per_pair_workers2": med(steady[2]),
        "steady_ratio_2_vs_1": med(steady[1]) / med(steady[2]),
        # the machine's: one bare loop over all the pairs against two at once over half each (no harness at all)
        "bare_steady_ratio_2_vs_1": med(machine), "bare_steady_ratio_2_vs_1_each": machine,
        "fixed_s_workers1": med([w - args.pairs * s for w, s in zip(walls[1], steady[1])]),
        "fixed_s_workers2": med([w - args.pairs * s for w, s in zip(walls[2], steady[2])]),
        "help_s_median": med(helps),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
