"""Chaos: interrupt a run, a Ray sweep or a training at a random moment with a random fault, resume it, and compare
with an uninterrupted one.

    .venv/bin/python benchmarks/bench_chaos.py                      # 50 trials of `regbench run` (minutes, niced)
    .venv/bin/python benchmarks/bench_chaos.py --runs 5             # a quick look
    .venv/bin/python benchmarks/bench_chaos.py --target sweep-ray --runs 5
    .venv/bin/python benchmarks/bench_chaos.py --target train --runs 5
    .venv/bin/python benchmarks/bench_chaos.py --target all         # --runs trials of each of the three

``--target run`` (the default): each trial is a 20-pair run on the simulator (a gaussian perturbation, so every pair
draws random numbers), cut at a random moment (after a random number of stored pairs, 0 to 19, plus a random part
of one pair's time; with 0, during start-up) by one of: kill -9 of the main process, kill -9 of one worker, kill -9
of the whole process group, SIGINT, SIGTERM. Then the same command with --resume runs to the end. One trial in five
starts on an empty simulator cache and is cut during its start-up or its scan generation. Afterwards the store is
compared with the uninterrupted run of the same seed: every pair exactly once, the same status and estimates bit
for bit.

``--target sweep-ray``: each trial is ``regbench sweep FILE --engine ray --workers 2`` over a 2-cell sweep file
(one method, two noise levels, ``--sweep-pairs`` pairs a cell) written into the trial's folder, on a private local
Ray instance; cut after a random number of pairs stored over both cells (0: during Ray's start-up or the scan
generation) by kill -9 of the driver, kill -9 of one Ray actor process (``ray::PairActor``: Ray restarts it and
runs its calls again, the sweep goes on), kill -9 of the whole process group, SIGINT or SIGTERM; then resumed with
``--resume``. Every cell's store is compared with an uninterrupted sweep's (same rows, estimates bit for bit).

``--target train``: each trial is a tiny ``regbench train --method dcp --preset mini`` (``--train-epochs`` epochs
of ``--train-pairs`` pairs on a one-sequence sim-train, 2 validation pairs, one thread), cut after a random number
of finished epochs plus a random part of one epoch (0: during start-up or the first epoch) by kill -9 of the main
process or of its group, SIGINT or SIGTERM; then ``train --resume`` (a plain ``train`` where no epoch was
checkpointed). Every tensor of every ``epoch-NNN.pt``, ``best.pt`` and ``weights.pt`` (weights and optimiser
state, loaded with ``torch.load(weights_only=True)``) must equal the uninterrupted training's.

For every target: no process of the trial left alive, after the fault and after the resume (the trial's session,
and every process that inherited its marker variable or names its Ray folder: raylet, gcs_server, ``ray::``
workers, agents), and no temporary left in its folders or the cache. The uninterrupted command runs twice (on an
empty cache, then on the filled one) and the two must agree too. Prints the counts per target; exits 1 when any
that must be zero is not.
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
TARGETS = ("run", "sweep-ray", "train")
COMPARED = ["status"] + [f"est_{k}" for k in range(12)] + ["rte_m", "rre_deg"]
MARKER = "REGBENCH_CHAOS_TRIAL"  # every process a trial's command starts inherits it (Ray's included)


# ---------------------------------------------------------------------------------------------------- processes


def session_processes(sid: int, marker: str | None = None, ray_dir: Path | None = None) -> list[int]:
    """Live (non-zombie) processes of session ``sid``: everything a trial's command started; with ``marker``, also
    every process whose environment holds it, and with ``ray_dir``, every process whose command line names it
    (Ray's processes, should one of them have left the session)."""
    tag = f"\0{MARKER}={marker}\0".encode() if marker else None
    named = f"{ray_dir}/".encode() if ray_dir else None  # its session folder is inside
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            fields = (entry / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        if fields[0] == "Z":
            continue
        if int(fields[3]) == sid:
            out.append(int(entry.name))
            continue
        try:
            if tag and tag in b"\0" + (entry / "environ").read_bytes() or \
                    named and named in (entry / "cmdline").read_bytes():
                out.append(int(entry.name))
        except OSError:  # gone, or another user's
            continue
    return out


def cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def wait_gone(sid: int, timeout_s: float, marker: str | None = None, ray_dir: Path | None = None) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not session_processes(sid, marker, ray_dir):
            return []
        time.sleep(0.1)
    return session_processes(sid, marker, ray_dir)


def kill_all(pids: list[int]) -> None:
    """Do not let one trial's orphans disturb the next."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def describe(pids: list[int]) -> str:
    names = [cmdline(pid).replace(b"\0", b" ").decode(errors="replace")[:60] for pid in pids[:5]]
    return ", ".join(f"{pid} {name}" for pid, name in zip(pids, names)) + (" ..." if len(pids) > 5 else "")


# ---------------------------------------------------------------------------------------------------- stores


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


def count_stored(out: Path) -> int:
    try:
        with sqlite3.connect(f"{(out / 'results.sqlite').as_uri()}?mode=ro", uri=True, timeout=1) as db:
            return db.execute("SELECT count(*) FROM pairs").fetchone()[0]
    except sqlite3.Error:
        return 0


def cache_temporaries(cache: Path) -> list[Path]:
    stray = []
    for pattern in ("sim/*/sequences/.tmp-*", "sim/*/sequences/.stale-*", "sim/*/poses/.*.tmp*", "sim/*/.*.tmp*",
                    "sim/*/sequences/*/velodyne/*.tmp*", "**/*.tmp"):
        stray += cache.glob(pattern)
    return stray


def compare_pairs(expected: dict, got: dict, rows: int, counts: Counter) -> None:
    """Pairs keyed alike (a pair id, or (cell, pair id)): lost, duplicated, foreign, differing."""
    counts["pairs lost"] += len(set(expected) - set(got))
    counts["pairs duplicated"] += rows - len(got)
    counts["pairs not in the baseline"] += len(set(got) - set(expected))
    counts["pairs differing"] += sum(expected[p] != got[p] for p in set(expected) & set(got))


# ---------------------------------------------------------------------------------------------------- targets


class RunTarget:
    """``regbench run`` on the simulator; the trial's folder is the run folder."""

    name = "run"
    unit = "pairs"
    faults = FAULTS
    grace_s = 1.5  # a worker dies with its parent at once; 1.5 s is generous
    keys = ["pairs lost", "pairs duplicated", "pairs not in the baseline", "pairs differing"]

    def __init__(self, args):
        self.args = args
        self.total = args.pairs

    def prepare(self, folder: Path) -> None:
        pass

    def command(self, folder: Path, resume: bool = False) -> list[str]:
        a = self.args
        cmd = [sys.executable, "-m", "regbench.cli", "run", "--method", a.method, "--split", "sim",
               "-s", f"frames={a.pairs + 1}", "--limit", str(a.pairs), "--workers", str(a.workers),
               "--threads", "1", "--seed", str(a.seed), "--perturb", "gaussian:sigma=0.05", "--out", str(folder)]
        return cmd + (["--resume"] if resume else [])

    def resumable(self, folder: Path) -> bool:
        return (folder / "results.sqlite").exists()

    def progress(self, folder: Path) -> int:
        return count_stored(folder)

    def unit_s(self, startup: float, duration: float) -> float:
        return max(duration - startup, 0.1) / self.total * self.args.workers  # one pair's time on one worker

    def workers(self, pid: int, marker: str) -> list[int]:
        return [p for p in session_processes(pid) if b"spawn_main" in cmdline(p)]

    def result(self, folder: Path):
        return stored(folder) if (folder / "results.sqlite").exists() else ({}, 0)

    def compare(self, expected, got) -> Counter:
        counts: Counter = Counter()
        compare_pairs(expected[0], got[0], got[1], counts)
        return counts

    def temporaries(self, folder: Path, cache: Path) -> list[Path]:
        return list(folder.glob("*.tmp*")) + cache_temporaries(cache)

    def summary(self, result) -> str:
        return f"{len(result[0])} pairs"


SWEEP_FILE = """\
# bench_chaos.py's sweep: two cells (one method, two noise levels) on the simulator
description = "bench_chaos: 2 cells"
limit = {pairs}
workers = 2
seeds = [{seed}]
splits = [{{ name = "sim", set = {{ frames = {frames} }} }}]

[[methods]]
name = "{method}"

[perturb.gaussian]
sigma = [0.03, 0.05]
on = "both"
"""


class SweepRayTarget:
    """``regbench sweep FILE --engine ray`` over a 2-cell file in the trial's folder, its cells in ``cells/``."""

    name = "sweep-ray"
    unit = "pairs"
    faults = FAULTS
    grace_s = 10.0  # Ray's workers notice their raylet's end through its socket: give them time
    keys = ["cells lost", "pairs lost", "pairs duplicated", "pairs not in the baseline", "pairs differing"]
    cells = 2

    def __init__(self, args):
        self.args = args
        self.total = args.sweep_pairs * self.cells

    def prepare(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        a = self.args
        (folder / "sweep.toml").write_text(SWEEP_FILE.format(pairs=a.sweep_pairs, seed=a.seed,
                                                             frames=a.sweep_pairs + 1, method=a.method))

    def command(self, folder: Path, resume: bool = False) -> list[str]:
        cmd = [sys.executable, "-m", "regbench.cli", "sweep", str(folder / "sweep.toml"), "--engine", "ray",
               "--workers", "2", "--out", str(folder / "cells")]
        return cmd + (["--resume"] if resume else [])

    def resumable(self, folder: Path) -> bool:
        return True  # a sweep resumes whatever it had stored, nothing included

    def stores(self, folder: Path) -> list[Path]:
        return sorted(p.parent for p in (folder / "cells").rglob("results.sqlite"))

    def progress(self, folder: Path) -> int:
        return sum(count_stored(cell) for cell in self.stores(folder))

    def unit_s(self, startup: float, duration: float) -> float:
        return max(duration - startup, 0.1) / self.total * 2  # one pair's time on one of the 2 actors

    def workers(self, pid: int, marker: str) -> list[int]:
        return [p for p in session_processes(pid, marker) if cmdline(p).startswith(b"ray::PairActor")]

    def result(self, folder: Path):
        values, rows, cells = {}, 0, set()
        for cell in self.stores(folder):
            name = str(cell.relative_to(folder / "cells"))
            cell_values, cell_rows = stored(cell)
            values.update({(name, p): v for p, v in cell_values.items()})
            rows += cell_rows
            cells.add(name)
        return values, rows, cells

    def compare(self, expected, got) -> Counter:
        counts: Counter = Counter()
        counts["cells lost"] += len(expected[2] - got[2])
        compare_pairs(expected[0], got[0], got[1], counts)
        return counts

    def temporaries(self, folder: Path, cache: Path) -> list[Path]:
        return list(folder.rglob("*.tmp*")) + cache_temporaries(cache)

    def summary(self, result) -> str:
        return f"{len(result[2])} cells, {len(result[0])} pairs"


class TrainTarget:
    """A tiny ``regbench train``; its folder is ``train/`` in the trial's folder."""

    name = "train"
    unit = "epochs"
    faults = ("kill9-main", "kill9-group", "sigint", "sigterm")
    grace_s = 1.5
    keys = ["epochs lost", "checkpoints lost", "checkpoints not in the baseline", "tensors differing"]
    CHECKPOINTS = ("best.pt", "weights.pt")

    def __init__(self, args):
        self.args = args
        self.total = args.train_epochs

    def prepare(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)

    def command(self, folder: Path, resume: bool = False) -> list[str]:
        a = self.args
        frames = a.train_pairs + 2  # one sequence: limit + 1 pairs, and the validation's 2
        cmd = [sys.executable, "-m", "regbench.cli", "train", "--method", "dcp", "--split", "sim-train",
               "--preset", "mini", "--epochs", str(a.train_epochs), "--limit", str(a.train_pairs),
               "--val-split", "sim-val", "--val-limit", "2", "-s", "sequences=1", "-s", f"frames={frames}",
               "-s", "beams=16", "-s", "azimuth_step_deg=0.6", "--threads", "1", "--seed", str(a.seed),
               "--out", str(folder / "train")]
        return cmd + (["--resume"] if resume else [])

    def epochs(self, folder: Path) -> list[Path]:
        return sorted((folder / "train").glob("epoch-*.pt"))

    def resumable(self, folder: Path) -> bool:
        return bool(self.epochs(folder))

    def progress(self, folder: Path) -> int:
        return len(self.epochs(folder))

    def unit_s(self, startup: float, duration: float) -> float:
        return max(duration - startup, 0.1) / max(self.total - 1, 1)  # one epoch after the first

    def workers(self, pid: int, marker: str) -> list[int]:
        return []

    def result(self, folder: Path):
        """checkpoint file name -> {tensor's path in the file: tensor}."""
        import torch

        files = {}
        for path in [*self.epochs(folder), *(folder / "train" / n for n in self.CHECKPOINTS)]:
            if path.exists():
                files[path.name] = dict(_tensors(torch.load(path, map_location="cpu", weights_only=True)))
        return files

    def compare(self, expected, got) -> Counter:
        import torch

        counts: Counter = Counter()
        for name in set(expected) - set(got):
            counts["epochs lost" if name.startswith("epoch-") else "checkpoints lost"] += 1
        counts["checkpoints not in the baseline"] += len(set(got) - set(expected))
        for name in set(expected) & set(got):
            a, b = expected[name], got[name]
            counts["tensors differing"] += len(set(a) ^ set(b)) + sum(
                not (a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and torch.equal(a[k], b[k]))
                for k in set(a) & set(b))
        return counts

    def temporaries(self, folder: Path, cache: Path) -> list[Path]:
        return list(folder.rglob("*.tmp*")) + cache_temporaries(cache)

    def summary(self, result) -> str:
        return f"{sum(n.startswith('epoch-') for n in result)} epochs, {sum(map(len, result.values()))} tensors"


def _tensors(obj, prefix: str = ""):
    import torch

    if torch.is_tensor(obj):
        yield prefix, obj
    elif isinstance(obj, dict):
        for key, value in obj.items():
            yield from _tensors(value, f"{prefix}/{key}")
    elif isinstance(obj, (list, tuple)):
        for k, value in enumerate(obj):
            yield from _tensors(value, f"{prefix}/{k}")


# ---------------------------------------------------------------------------------------------------- trials


class Trial:
    """One command's processes: the marker they inherit, and (sweeps) the private folder of their Ray instance."""

    serial = 0

    def __init__(self, target, cache: Path):
        Trial.serial += 1
        self.marker = f"{os.getpid()}-{target.name}-{Trial.serial}"
        self.env = dict(environment(cache), **{MARKER: self.marker})
        self.ray_dir = None
        if isinstance(target, SweepRayTarget):  # short: Ray's socket paths live under it (108 bytes at most)
            self.ray_dir = Path("/tmp") / f"rbchaos-{os.getpid()}-{Trial.serial}"
            self.env["RAY_TMPDIR"] = str(self.ray_dir)

    def leftovers(self, sid: int, grace_s: float) -> list[int]:
        orphans = wait_gone(sid, grace_s, self.marker, self.ray_dir)
        self.described = describe(orphans)  # before they are killed: what they were
        kill_all(orphans)
        return orphans

    def clean(self) -> None:
        if self.ray_dir:
            shutil.rmtree(self.ray_dir, ignore_errors=True)


def wait_for_moment(proc: subprocess.Popen, target, folder: Path, after: int, delay_s: float) -> bool:
    """Wait until ``after`` units of ``target``'s work are stored in ``folder``, then ``delay_s`` more; False when the command ended first.
    Moments are counted in units of work, not seconds, so that they fall inside the run whatever the machine's load."""
    while after and target.progress(folder) < after:
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    deadline = time.monotonic() + delay_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return proc.poll() is None


def inject(proc: subprocess.Popen, fault: str, target, marker: str) -> bool:
    """Deliver ``fault`` to a running trial; False when the run had already ended."""
    if proc.poll() is not None:
        return False
    if fault == "kill9-worker":
        while proc.poll() is None:  # a worker may still be starting: hit the first one that exists
            pids = target.workers(proc.pid, marker)
            if pids:
                try:
                    os.kill(random.choice(pids), signal.SIGKILL)
                except ProcessLookupError:
                    continue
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


def timed_run(target, folder: Path, cache: Path, counts: Counter) -> tuple[float, float]:
    """An uninterrupted command: (seconds until its first unit of work was stored, seconds in all)."""
    target.prepare(folder)
    trial = Trial(target, cache)
    log = folder.parent / f"{folder.name}.log"
    start = time.monotonic()
    with open(log, "wb") as err:
        proc = subprocess.Popen(target.command(folder), env=trial.env, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True)
        while target.progress(folder) == 0 and proc.poll() is None:
            time.sleep(0.02)
        first = time.monotonic() - start  # imports, scan generation on an empty cache, listing the pairs, Ray
        code = proc.wait()
    duration = time.monotonic() - start
    counts["orphans of the uninterrupted runs"] += len(trial.leftovers(proc.pid, target.grace_s))
    trial.clean()
    if code != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-3:]
        raise SystemExit(f"the uninterrupted {target.name} failed (exit {code}): {tail}")
    return first, duration


def chaos(target, args, faults: list[str], root: Path) -> Counter:
    """``args.runs`` trials of ``target`` in ``root``; the counts."""
    counts: Counter = Counter()
    root.mkdir(parents=True)
    cache = root / "cache"
    base = root / "baseline"
    cold_startup, _ = timed_run(target, base, cache, counts)  # fills the cache: its start-up includes generation
    cold = target.result(base)
    shutil.rmtree(base)
    startup, duration = timed_run(target, base, cache, counts)
    unit_s = target.unit_s(startup, duration)
    expected = target.result(base)
    counts["baselines differing"] += sum(target.compare(cold, expected)[k] for k in target.keys)
    print(f"{target.name} baseline: {target.summary(expected)} in {duration:.1f} s, the first of its "
          f"{target.total} {target.unit} after {startup:.1f} s; on an empty cache the first after {cold_startup:.1f} s",
          flush=True)

    for n in range(args.runs):
        fault = random.choice(faults)
        fresh = random.random() < args.fresh_cache
        trial_cache = root / f"cache-{n}" if fresh else cache
        folder = root / f"trial-{n:03d}"
        target.prepare(folder)
        # the moment: after k stored units plus a random part of one unit's time; k = 0: during start-up (and, on
        # a fresh cache, always, so that the fault lands in the start-up or the scan generation)
        after = 0 if fresh else random.randrange(target.total)
        delay = random.uniform(0.0, cold_startup if fresh else startup) if after == 0 else random.uniform(0.0, unit_s)
        trial = Trial(target, trial_cache)
        proc = subprocess.Popen(target.command(folder), env=trial.env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
        hit = wait_for_moment(proc, target, folder, after, delay) and \
            inject(proc, fault, target, trial.marker)
        proc.wait()
        counts[f"fault {fault}"] += hit
        counts["faults injected"] += hit
        counts["finished before the fault"] += not hit
        orphans = trial.leftovers(proc.pid, target.grace_s)
        counts["orphans"] += len(orphans)
        if orphans:
            print(f"trial {n}: orphans after the fault: {trial.described}", flush=True)
        trial.clean()
        resumes = 0
        while True:
            resumes += 1
            again = Trial(target, trial_cache)
            done = subprocess.Popen(target.command(folder, resume=target.resumable(folder)), env=again.env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)
            _, stderr = done.communicate()
            left = again.leftovers(done.pid, target.grace_s)
            again.clean()
            counts["orphans after the resume"] += len(left)
            if left:
                print(f"trial {n}: orphans after the resume: {again.described}", flush=True)
            if done.returncode == 0 or resumes == 3:
                break
        if done.returncode != 0:
            counts["resumes that failed"] += 1
            print(f"trial {n}: resume failed: {stderr.strip().splitlines()[-1:]}", flush=True)
        found = target.compare(expected, target.result(folder))
        counts.update(found)
        stray = target.temporaries(folder, trial_cache)
        counts["stray temporaries"] += len(stray)
        counts["extra resumes"] += resumes - 1
        lost = sum(v for k, v in found.items() if "lost" in k)
        differing = sum(v for k, v in found.items() if "differing" in k)
        note = f"{fault:<12} after {after:2d} {target.unit} + {delay:4.1f} s{' (fresh cache)' if fresh else ''}: " + \
            ("injected" if hit else "run ended first") + \
            f", lost {lost}, differing {differing}, orphans {len(orphans)}, stray {len(stray)}"
        print(f"{target.name} trial {n:3d}: {note}", flush=True)
        if stray:
            print(f"  stray: {', '.join(str(p) for p in stray[:5])}", flush=True)
        shutil.rmtree(folder, ignore_errors=True)
        if fresh:
            shutil.rmtree(trial_cache, ignore_errors=True)
    return counts


BAD = ["baselines differing", "orphans", "orphans after the resume", "orphans of the uninterrupted runs",
       "stray temporaries", "resumes that failed"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", choices=[*TARGETS, "all"], default="run",
                        help="What is interrupted: `regbench run`, a Ray sweep, `regbench train`, or each in turn.")
    parser.add_argument("--runs", type=int, default=50, help="Trials (of each target, with --target all).")
    parser.add_argument("--pairs", type=int, default=20, help="run: pairs of the run.")
    parser.add_argument("--workers", type=int, default=2, help="run: worker processes.")
    parser.add_argument("--method", default="icp", help="run, sweep-ray: the method.")
    parser.add_argument("--sweep-pairs", type=int, default=8, help="sweep-ray: pairs of each of the 2 cells.")
    parser.add_argument("--train-epochs", type=int, default=2, help="train: epochs.")
    parser.add_argument("--train-pairs", type=int, default=4, help="train: training pairs an epoch.")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--chaos-seed", type=int, default=0, help="Seed of the fault schedule.")
    parser.add_argument("--faults", default=None,
                        help=f"The faults to draw from, comma-separated, of {', '.join(FAULTS)} [default: all that "
                             f"apply to the target; train has no worker to kill].")
    parser.add_argument("--fresh-cache", type=float, default=0.2, help="Share of trials on an empty sim cache.")
    parser.add_argument("--dir", type=Path, default=Path.home() / "regbench-train" / "integrity" / "chaos",
                        help="Working folder (emptied first).")
    args = parser.parse_args()
    chosen = None
    if args.faults is not None:
        chosen = [f for f in args.faults.split(",") if f]
        if not chosen or set(chosen) - set(FAULTS):
            parser.error(f"--faults: choose from {', '.join(FAULTS)}")
    names = TARGETS if args.target == "all" else (args.target,)
    targets = {"run": RunTarget, "sweep-ray": SweepRayTarget, "train": TrainTarget}
    plan = []
    for name in names:
        target = targets[name](args)
        faults = [f for f in (chosen or target.faults) if f in target.faults]
        if not faults:
            if args.target != "all":
                parser.error(f"--faults: none applies to {name} (choose from {', '.join(target.faults)})")
            print(f"{name}: none of --faults applies; skipped", flush=True)
            continue
        plan.append((target, faults))
    random.seed(args.chaos_seed)
    shutil.rmtree(args.dir, ignore_errors=True)
    args.dir.mkdir(parents=True)

    bad = 0
    for target, faults in plan:
        counts = chaos(target, args, faults, args.dir / target.name)
        print(f"\n{target.name}: counts over {args.runs} trials:")
        for key in ["faults injected", *[f"fault {f}" for f in target.faults], "finished before the fault",
                    *target.keys, "baselines differing", "orphans", "orphans after the resume",
                    "orphans of the uninterrupted runs", "stray temporaries", "resumes that failed", "extra resumes"]:
            print(f"  {key:<34} {counts[key]}")
        print(flush=True)
        bad += sum(counts[k] for k in [*target.keys, *BAD])
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
