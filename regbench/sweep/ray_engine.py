"""The Ray engine: every pair of every cell is a Ray task running the local pool's per-pair evaluation.

- Warm workers: each Ray worker process keeps the evaluators (method + split) it built, keyed by the cell's run
  fingerprint, so a learned model loads once per worker process and cell, not once per pair.
- The driver is the only writer: tasks return rows, the driver stores them (see ``driver.py``).
- Failures as in the local pool: a method that raises or returns garbage fails its pair inside the task; a task
  whose worker process died (a segfault, the OOM killer, a lost node) is retried by Ray up to ``MAX_RETRIES``
  times, then the pair fails with the reason; a pair past ``--timeout`` (counted, as in the pool, from when its worker has read it) is cancelled, its worker killed, and it
  fails; a data error fails its cell alone.
- Data: workers read scans themselves from a data root every node sees, or, with ``ship_data``, the driver reads
  each pair's prepared scans and ships them through the object store. Simulator sequences are generated once,
  by the driver, before any task runs; workers never simulate (they fail the cell with a clear message instead).
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ..errors import RegbenchError
from ..runner import RunFolder
from ..worker import THREAD_VARS, load_scored_pair, missing_result, score_failure

MAX_RETRIES = 3  # a task whose worker process died is run again this many times
EVALUATORS_PER_WORKER = 4  # cells whose method + split a worker process keeps built
LOCAL_OBJECT_STORE_BYTES = 512 * 2**20  # a local instance's object store: in-flight shipped clouds, a few MB each

LOOPBACK_ONLY_VAR = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
STARTUP_TIMEOUT_S = 300.0  # from hand-out to "started": a fresh worker process imports and builds the method

_evaluators: OrderedDict[str, Any] = OrderedDict()  # in each Ray worker process: fingerprint -> PairEvaluator


def _evaluate(key: str, recipe, threads: int, spec, clouds):
    """The task body, in a Ray worker (a streaming task): yields ("started", row) once the pair is read and
    perturbed (the method's clock starts then), then ("done", row); or ("fatal", message) for a data error."""
    import warnings

    from ..errors import DataWarning
    from ..pool import _one_line
    from ..worker import PairEvaluator, pin_cpus

    warnings.simplefilter("ignore", DataWarning)  # the driver has said it once
    if not _evaluators:  # a fresh Ray worker: held to its share of CPUs, as a pool worker is (which share: by pid)
        pin_cpus(threads, os.getpid())
    try:
        evaluator = _evaluators.get(key)
        if evaluator is None:
            evaluator = _evaluators[key] = PairEvaluator(recipe, threads)
            while len(_evaluators) > EVALUATORS_PER_WORKER:
                _evaluators.popitem(last=False)
        _evaluators.move_to_end(key)
        missed = missing_result(spec)
        if missed is not None:
            yield "done", missed
            return
        pair, result = load_scored_pair(evaluator.split, recipe.seed, spec, clouds)
    except Exception as exc:  # noqa: BLE001 - a data error stops the cell with this message
        yield "fatal", _one_line(exc)
        return
    yield "started", result
    # shipped clouds: the metrics that read the dataset (3DMatch's gt.info) are scored by the driver, which has it
    yield "done", evaluator.score(spec, pair, result, with_dataset=clouds is None)


@dataclass
class _Task:
    folder: RunFolder
    spec: Any
    deadline: float
    started: Any = None  # the PairResult a lost pair is scored from, once the worker sent it


class RayEngine:
    """Pairs as Ray tasks on a local instance (``num_cpus`` CPUs) or on the cluster at ``address``."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, threads: int = 1,
                 ship_data: bool = False):
        if num_cpus is not None and num_cpus < 1:
            raise RegbenchError(f"--workers must be >= 1, got {num_cpus}")
        self.address, self.num_cpus, self.threads, self.ship_data = address, num_cpus, threads, ship_data
        self.owned = False
        self.ray = None
        self.task = None
        self._slots_at = 0.0
        self._slots = 1

    def start(self) -> None:
        if not self.address and "ray" not in sys.modules:
            # A private instance listens on the loopback only: Ray's own switch for machines that are no cluster
            # (read when ray is imported), which keeps the node address 127.0.0.1 instead of the host's.
            os.environ.setdefault(LOOPBACK_ONLY_VAR, "0")
        try:
            import ray
        except ImportError:
            raise RegbenchError("--engine ray needs Ray: pip install 'regbench[ray]'") from None
        self.ray = ray
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
            try:
                if self.address:
                    ray.init(address=self.address, **kwargs)
                else:  # a private instance on this machine, no dashboard
                    ray.init(num_cpus=self.num_cpus or os.cpu_count(), include_dashboard=False,
                             object_store_memory=LOCAL_OBJECT_STORE_BYTES, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"the Ray cluster at {self.address!r}" if self.address else "a local Ray instance"
                raise RegbenchError(f"cannot start or reach {where}: {str(exc).splitlines()[0]}") from None
            self.owned = True
        env = {var: str(self.threads) for var in THREAD_VARS}
        env["REGBENCH_SIM_NO_GENERATE"] = "1"
        from ..datasets.roots import cache_root

        env["REGBENCH_CACHE"] = str(cache_root().resolve())  # the driver's cache: the same path on a shared disk
        self.task = ray.remote(_evaluate).options(num_cpus=self.threads, max_retries=MAX_RETRIES,
                                                   retry_exceptions=False, num_returns="streaming",
                                                   runtime_env={"env_vars": env})

    def close(self) -> None:
        if self.owned and self.ray is not None:
            self.ray.shutdown()
        self.owned = False

    def slots(self) -> int:
        """Tasks to keep in flight: one per task-sized share of the cluster's CPUs, plus a few so that no CPU
        waits on the driver (re-read every 10 s: a cluster can grow or shrink)."""
        if time.monotonic() - self._slots_at > 10:
            cpus = self.ray.cluster_resources().get("CPU", 1)
            share = max(1, int(cpus // self.threads))
            self._slots, self._slots_at = share + max(1, share // 4), time.monotonic()
        return self._slots

    def run(self, folders: list[RunFolder]) -> Iterator[tuple[str, RunFolder, object]]:
        queue = deque((folder, spec) for folder in folders for spec in folder.todo)  # in cell order
        keys = {id(f): hashlib.sha256(repr((f.plan.opts.recipe, f.plan.opts.threads)).encode()).hexdigest()[:16]
                for f in folders}
        started: set[int] = set()
        failed: set[int] = set()
        inflight: dict[Any, _Task] = {}
        while queue or inflight:
            while queue and len(inflight) < self.slots():
                folder, spec = queue.popleft()
                if id(folder) in failed:
                    continue
                if id(folder) not in started:
                    started.add(id(folder))
                    yield "start", folder, None
                clouds = folder.plan.split.load_clouds(spec) if self.ship_data else None
                opts = folder.plan.opts
                gen = self.task.remote(keys[id(folder)], opts.recipe, opts.threads, spec, clouds)
                inflight[gen] = _Task(folder, spec, time.monotonic() + STARTUP_TIMEOUT_S)
            if not inflight:
                continue
            timeout = max(0.0, min(t.deadline for t in inflight.values()) - time.monotonic())
            ready, rest = self.ray.wait(list(inflight), num_returns=1, timeout=timeout)
            if ready and rest:  # take every result that is in, not one per round trip
                ready += self.ray.wait(rest, num_returns=len(rest), timeout=0)[0]
            for gen in ready:
                task = inflight[gen]
                kind, payload = self._next(gen, task)
                if kind == "started":
                    task.started = payload
                    task.deadline = time.monotonic() + task.folder.plan.opts.timeout_s
                    continue
                del inflight[gen]
                if id(task.folder) in failed:
                    continue
                if kind == "fatal":
                    failed.add(id(task.folder))
                    yield "failed", task.folder, payload
                else:
                    yield "row", task.folder, payload
            now = time.monotonic()
            for gen, task in list(inflight.items()):
                if now > task.deadline:
                    self.ray.cancel(gen, force=True)
                    del inflight[gen]
                    if id(task.folder) in failed:
                        continue
                    if task.started is None:
                        yield "failed", task.folder, f"a Ray worker did not start within {STARTUP_TIMEOUT_S:g} s"
                        failed.add(id(task.folder))
                    else:
                        timeout_s = task.folder.plan.opts.timeout_s
                        yield "row", task.folder, score_failure(task.started, f"timeout: no result after {timeout_s:g} s")

    def _next(self, gen, task: _Task) -> tuple[str, Any]:
        ray = self.ray
        try:
            kind, payload = ray.get(next(gen))
        except StopIteration:
            return "fatal", "a Ray task ended without a result"
        except ray.exceptions.RayTaskError as exc:  # the task body catches everything: a bug, not a data error
            return "fatal", str(exc).splitlines()[0]
        except ray.exceptions.RayError as exc:  # its worker process died, and so did every retry
            reason = f"worker process died ({type(exc).__name__}), also in {MAX_RETRIES} retries"
            return "done", self._lost(task, reason)
        if kind == "done" and self.ship_data:
            payload.scores = _rescored(task.folder, task.spec, payload)
        return kind, payload

    @staticmethod
    def _lost(task: _Task, reason: str):
        """The failed row of a pair whose task gave no result: scored at its initial guess, as the local pool does
        (read again here if it died before it said so)."""
        started = task.started
        if started is None:
            _, started = load_scored_pair(task.folder.plan.split, task.folder.plan.opts.recipe.seed, task.spec)
        return score_failure(started, reason)


def _rescored(folder: RunFolder, spec, result) -> dict[str, Any]:
    """A shipped pair's scores: the worker's, with the columns it left NULL (the metrics that read the dataset,
    e.g. 3DMatch's gt.info, which a worker without the data cannot) scored here with the driver's dataset."""
    from ..metric import ScoredPair, score_pair

    s = result.scores
    here = score_pair(ScoredPair(result.pair_id, result.T_est, result.T_gt, result.T_init, result.status == "ok",
                                 s.get("time_s", float("nan")), s.get("mem_mb", float("nan")), spec,
                                 folder.plan.split.dataset))
    return {**here, **{k: v for k, v in s.items() if v is not None}}
