"""Chaos: interrupt a run at a random moment with a random fault, resume it, and compare with an uninterrupted run.

    .venv/bin/python benchmarks/bench_chaos.py                 # 50 trials (minutes: niced, it takes long)
    .venv/bin/python benchmarks/bench_chaos.py --runs 5        # a quick look

Each trial is a 20-pair run on the simulator (a gaussian perturbation, so every pair draws random numbers), cut at a
random moment (after a random number of stored pairs, 0 to 19, plus a random part of one pair's time; with 0,
during start-up) by one of: kill -9 of the main process, kill -9 of one
worker, kill -9 of the whole process group, SIGINT, SIGTERM. Then the same command with --resume runs to the end.
One trial in five starts on an empty simulator cache and is cut during its start-up or its scan generation.

Afterwards the store is compared with the uninterrupted run of the same seed: every pair exactly once, the same
status and estimates bit for bit; no process of the trial left alive; no temporary left in the run folder or the
cache. Prints the counts; exits 1 when any is not zero.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import sqlite3
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FAULTS = ("kill9-main", "kill9-worker", "kill9-group", "sigint", "sigterm")
COMPARED = ["status"] + [f"est_{k}" for k in range(12)] + ["rte_m", "rre_deg"]


def command(args, out: Path, resume: bool = False) -> list[str]:
    cmd = [sys.executable, "-m", "regbench.cli", "run", "--method", args.method, "--split", "sim",
           "-s", f"frames={args.pairs + 1}", "--limit", str(args.pairs), "--workers", str(args.workers),
           "--threads", "1", "--seed", str(args.seed), "--perturb", "gaussian:sigma=0.05", "--out", str(out)]
    return cmd + (["--resume"] if resume else [])


def environment(cache: Path) -> dict[str, str]:
    env = dict(os.environ, REGBENCH_CACHE=str(cache), OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    env.pop("COLUMNS", None)
    return env


def stored(out: Path) -> tuple[dict[str, tuple], int]:
    """pair id -> the compared values (floats as their bytes, NaN-safe), and the number of rows."""
    with sqlite3.connect(f"{(out / 'results.sqlite').as_uri()}?mode=ro", uri=True) as db:
        rows = db.execute(f"SELECT pair_id, {', '.join(COMPARED)} FROM pairs").fetchall()
    values = {r[0]: tuple(struct.pack("<d", v) if isinstance(v, float) else v for v in r[1:]) for r in rows}
    return values, len(rows)


def session_processes(sid: int) -> list[int]:
    """Live (non-zombie) processes of session ``sid``: everything a trial's command started."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:
            out.append(int(entry.name))
    return out


def workers_of(pid: int) -> list[int]:
    found = []
    for child in session_processes(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline:
            found.append(child)
    return found


def temporaries(out: Path, cache: Path) -> list[Path]:
    stray = list(out.glob("*.tmp*"))
    for pattern in ("sim/*/sequences/.tmp-*", "sim/*/sequences/.stale-*", "sim/*/poses/.*.tmp*", "sim/*/.*.tmp*",
                    "sim/*/sequences/*/velodyne/*.tmp*", "**/*.tmp"):
        stray += cache.glob(pattern)
    return stray


def wait_gone(sid: int, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive = session_processes(sid)
        if not alive:
            return []
        time.sleep(0.1)
    return session_processes(sid)


def count_stored(out: Path) -> int:
    try:
        with sqlite3.connect(f"{(out / 'results.sqlite').as_uri()}?mode=ro", uri=True, timeout=1) as db:
            return db.execute("SELECT count(*) FROM pairs").fetchone()[0]
    except sqlite3.Error:
        return 0


def wait_for_moment(proc: subprocess.Popen, out: Path, after_pairs: int, delay_s: float) -> bool:
    """Wait until ``after_pairs`` pairs are stored, then ``delay_s`` more; False when the run ended first.
    Moments are counted in pairs, not seconds, so that they fall inside the run whatever the machine's load."""
    while after_pairs and count_stored(out) < after_pairs:
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    deadline = time.monotonic() + delay_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return proc.poll() is None


def inject(proc: subprocess.Popen, fault: str) -> bool:
    """Deliver ``fault`` to a running trial; False when the run had already ended."""
    if proc.poll() is not None:
        return False
    if fault == "kill9-worker":
        while proc.poll() is None:  # a worker may still be starting: hit the first one that exists
            pids = workers_of(proc.pid)
            if pids:
                os.kill(random.choice(pids), signal.SIGKILL)
                return True
            time.sleep(0.02)
        return False
    try:
        if fault == "kill9-group":
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, {"kill9-main": signal.SIGKILL, "sigint": signal.SIGINT, "sigterm": signal.SIGTERM}[fault])
    except ProcessLookupError:
        return False
    return True


def timed_run(args, out: Path, cache: Path) -> tuple[float, float]:
    """An uninterrupted run: (seconds until its first pair was stored, seconds in all)."""
    start = time.monotonic()
    proc = subprocess.Popen(command(args, out), env=environment(cache), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    while count_stored(out) == 0 and proc.poll() is None:
        time.sleep(0.02)
    first = time.monotonic() - start  # imports, scan generation on an empty cache, listing the pairs
    if proc.wait() != 0:
        raise SystemExit("the uninterrupted run failed")
    return first, time.monotonic() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--method", default="icp")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--chaos-seed", type=int, default=0, help="Seed of the fault schedule.")
    parser.add_argument("--faults", default=",".join(FAULTS), help="The faults to draw from, comma-separated.")
    parser.add_argument("--fresh-cache", type=float, default=0.2, help="Share of trials on an empty sim cache.")
    parser.add_argument("--dir", type=Path, default=Path.home() / "regbench-train" / "integrity" / "chaos",
                        help="Working folder (emptied first).")
    args = parser.parse_args()
    faults = [f for f in args.faults.split(",") if f]
    if not faults or set(faults) - set(FAULTS):
        parser.error(f"--faults: choose from {', '.join(FAULTS)}")
    random.seed(args.chaos_seed)
    shutil.rmtree(args.dir, ignore_errors=True)
    args.dir.mkdir(parents=True)
    cache = args.dir / "cache"

    base = args.dir / "baseline"
    cold_startup, _ = timed_run(args, base, cache)  # fills the cache: its start-up includes the scan generation
    shutil.rmtree(base)
    startup, duration = timed_run(args, base, cache)
    pair_s = max(duration - startup, 0.1) / args.pairs * args.workers  # one pair's time on one worker
    expected, _ = stored(base)
    print(f"baseline: {len(expected)} pairs in {duration:.1f} s, the first after {startup:.1f} s "
          f"({args.method}, {args.workers} workers); on an empty cache the first after {cold_startup:.1f} s",
          flush=True)

    counts: Counter = Counter()
    for trial in range(args.runs):
        fault = random.choice(faults)
        fresh = random.random() < args.fresh_cache
        trial_cache = args.dir / f"cache-{trial}" if fresh else cache
        out = args.dir / f"trial-{trial:03d}"
        # the moment: after k stored pairs plus a random part of one pair's time; k = 0: during start-up (and, on a
        # fresh cache, always, so that the fault lands in the start-up or the scan generation)
        after = 0 if fresh else random.randrange(args.pairs)
        delay = random.uniform(0.0, cold_startup if fresh else startup) if after == 0 else random.uniform(0.0, pair_s)
        proc = subprocess.Popen(command(args, out), env=environment(trial_cache), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        hit = wait_for_moment(proc, out, after, delay) and inject(proc, fault)
        proc.wait()
        counts[f"fault {fault}"] += hit
        counts["faults injected"] += hit
        counts["finished before the fault"] += not hit
        orphans = wait_gone(proc.pid, 1.5)  # a worker dies with its parent at once; 1.5 s is generous
        counts["orphans"] += len(orphans)
        for pid in orphans:  # do not let one trial's orphan disturb the next
            os.kill(pid, signal.SIGKILL)
        resumes = 0
        while True:
            resumes += 1
            done = subprocess.run(command(args, out, resume=(out / "results.sqlite").exists()),
                                  env=environment(trial_cache), capture_output=True, text=True,
                                  start_new_session=True)
            if done.returncode == 0 or resumes == 3:
                break
        if done.returncode != 0:
            counts["resumes that failed"] += 1
            print(f"trial {trial}: resume failed: {done.stderr.strip().splitlines()[-1:]}", flush=True)
        got, rows = stored(out) if (out / "results.sqlite").exists() else ({}, 0)
        lost = set(expected) - set(got)
        differing = [p for p in set(expected) & set(got) if expected[p] != got[p]]
        stray = temporaries(out, trial_cache)
        counts["pairs lost"] += len(lost)
        counts["pairs duplicated"] += rows - len(got)
        counts["pairs not in the baseline"] += len(set(got) - set(expected))
        counts["pairs differing"] += len(differing)
        counts["stray temporaries"] += len(stray)
        counts["extra resumes"] += resumes - 1
        note = f"{fault:<12} after {after:2d} pairs + {delay:4.1f} s{' (fresh cache)' if fresh else ''}: " + \
            ("injected" if hit else "run ended first") + \
            f", lost {len(lost)}, differing {len(differing)}, orphans {len(orphans)}, stray {len(stray)}"
        print(f"trial {trial:3d}: {note}", flush=True)
        shutil.rmtree(out, ignore_errors=True)
        if fresh:
            shutil.rmtree(trial_cache, ignore_errors=True)

    print("\ncounts over", args.runs, "trials:")
    for key in ["faults injected", *[f"fault {f}" for f in FAULTS], "finished before the fault", "pairs lost",
                "pairs duplicated", "pairs not in the baseline", "pairs differing", "orphans", "stray temporaries",
                "resumes that failed", "extra resumes"]:
        print(f"  {key:<28} {counts[key]}")
    bad = sum(counts[k] for k in ("pairs lost", "pairs duplicated", "pairs not in the baseline", "pairs differing",
                                  "orphans", "stray temporaries", "resumes that failed"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
