"""The Ray engine: the pairs of every cell are evaluated by warm Ray actors, one per task-sized share of the
cluster's CPUs, running the local pool's per-pair evaluation.

- Warm workers: each actor keeps the evaluators (method + split) it built, keyed by the cell's run fingerprint, so
  a learned model loads once per actor and cell, not once per pair. An actor call costs ~1.3 ms on the 2-core
  development machine against ~4.5 ms for a streaming task (the first version of this engine: docs/scale.md).
- The driver is the only writer: calls return rows, the driver stores them (see ``driver.py``).
- Each actor has two pairs queued (``CALLS_PER_ACTOR``: the one it runs and the next, so that it never waits on
  the driver; a cell's first also has the call that builds its method before it); calls on one actor run in order,
  so the driver knows which pair each actor works on, and since when.
- Failures as in the local pool: a method that raises or returns garbage fails its pair inside the call; an actor
  whose process died (a segfault, the OOM killer, a lost node) is restarted by Ray, which runs its pending calls
  again, up to ``MAX_RETRIES`` times a call. Each death spends a retry of every call the actor had, so a pair
  out of retries is run once more *alone* on an actor (nothing queued behind it or before it): a pair queued
  behind one that kills its worker every time then finishes, and the killer fails with the reason; a pair past
  ``--timeout`` (counted from when its actor took it up, reading included) fails, and its actor is killed and
  replaced; a data error fails its cell alone. Building a cell's method (a model to load) is a call of its own, under
  ``STARTUP_TIMEOUT_S``, so it never counts against a pair's timeout.
- Data: workers read scans themselves from a data root every node sees, or, with ``ship_data``, the driver reads
  each pair's prepared scans and ships them through the object store. Simulator sequences are generated once,
  by the driver, before any pair runs; workers never simulate (they fail the cell with a clear message instead).
"""

from __future__ import annotations

import hashlib
import os
import sys
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from ..errors import RegbenchError
from ..runs.folder import RunFolder
from .worker import THREAD_VARS, load_scored_pair, missing_result, score_failure

MAX_RETRIES = 3  # Ray runs a call whose actor's process died again this many times (on the restarted actor)
EVALUATORS_PER_WORKER = 4  # cells whose method + split an actor keeps built
CALLS_PER_ACTOR = 2  # pairs queued on an actor: the one it runs and the next, so that it never waits on the driver
LOCAL_OBJECT_STORE_BYTES = 512 * 2**20  # a local instance's object store: in-flight shipped clouds, a few MB each

LOOPBACK_ONLY_VAR = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
STARTUP_TIMEOUT_S = 300.0  # for an actor to start, import and build a cell's method (a model to load)
RESIZE_EVERY_S = 10.0  # how often the number of actors follows the cluster's CPUs


class PairActor:
    """A Ray worker process (wrapped by ``ray.remote`` in :meth:`RayEngine.start`): builds each cell's evaluator
    once and evaluates that cell's pairs one call at a time."""

    def __init__(self, threads: int):
        import warnings

        from ..errors import DataWarning
        from .worker import pin_cpus

        warnings.simplefilter("ignore", DataWarning)  # the driver has said it once
        pin_cpus(threads, os.getpid())  # held to its share of the CPUs, as a pool worker is (which share: by pid)
        self.evaluators: OrderedDict[str, Any] = OrderedDict()

    def _evaluator(self, key: str, recipe, threads: int):
        from .worker import PairEvaluator

        evaluator = self.evaluators.get(key)
        if evaluator is None:
            evaluator = self.evaluators[key] = PairEvaluator(recipe, threads)
            while len(self.evaluators) > EVALUATORS_PER_WORKER:
                self.evaluators.popitem(last=False)
        self.evaluators.move_to_end(key)
        return evaluator

    def prepare(self, key: str, recipe, threads: int) -> tuple[str, Any]:
        """Build a cell's method and split: ("ready", None), or ("fatal", message) for a data error."""
        from .pool import _one_line

        try:
            self._evaluator(key, recipe, threads)
        except Exception as exc:  # noqa: BLE001 - a data error stops the cell with this message
            return "fatal", _one_line(exc)
        return "ready", None

    def evaluate(self, key: str, recipe, threads: int, spec, clouds) -> tuple[str, Any]:
        """("done", row), or ("fatal", message) for a data error. Builds the evaluator itself where the actor lost
        it (restarted after its process died)."""
        from .pool import _one_line

        try:
            evaluator = self._evaluator(key, recipe, threads)
            missed = missing_result(spec)
            if missed is not None:
                return "done", missed
            pair, result = load_scored_pair(evaluator.split, recipe.seed, spec, clouds)
        except Exception as exc:  # noqa: BLE001 - a data error stops the cell with this message
            return "fatal", _one_line(exc)
        # shipped clouds: the metrics that read the dataset (3DMatch's gt.info) are scored by the driver, which has it
        return "done", evaluator.score(spec, pair, result, with_dataset=clouds is None)


@dataclass
class _Call:
    ref: Any
    folder: RunFolder
    spec: Any = None  # None: the call that builds the cell's method
    limit_s: float = 0.0  # how long it may run once its actor takes it up
    alone: bool = False  # a pair run again alone on its actor, after its retries were spent beside another

    @property
    def builds(self) -> bool:
        return self.spec is None


@dataclass
class _Actor:
    handle: Any
    calls: list = field(default_factory=list)  # in the order the actor runs them
    head_since: float = 0.0  # when the first of ``calls`` was taken up (when the one before it returned)
    built: set = field(default_factory=set)  # cells whose method it has built (or has a call queued to build)

    def pairs(self) -> int:
        return sum(not c.builds for c in self.calls)

    def room(self) -> int:
        """Pairs it can take now (none beside a pair that runs alone)."""
        return 0 if any(c.alone for c in self.calls) else CALLS_PER_ACTOR - self.pairs()

    def deadline(self) -> float:
        return self.head_since + self.calls[0].limit_s


class RayEngine:
    """Pairs evaluated by warm actors on a local instance (``num_cpus`` CPUs) or on the cluster at ``address``."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, threads: int = 1,
                 ship_data: bool = False):
        if num_cpus is not None and num_cpus < 1:
            raise RegbenchError(f"--workers must be >= 1, got {num_cpus}")
        self.address, self.num_cpus, self.threads, self.ship_data = address, num_cpus, threads, ship_data
        self.owned = False
        self.ray = None
        self.actor_class = None

    @classmethod
    def from_options(cls, options, sweep_workers: int) -> RayEngine:
        return cls(address=options.address, num_cpus=None if options.address else options.workers,
                   threads=options.threads, ship_data=options.ship_data)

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
        # max_restarts=-1: an actor whose process died always comes back; each call is retried MAX_RETRIES times
        self.actor_class = ray.remote(PairActor).options(
            num_cpus=self.threads, max_restarts=-1, max_task_retries=MAX_RETRIES, runtime_env={"env_vars": env})

    def close(self) -> None:
        if self.owned and self.ray is not None:
            self.ray.shutdown()
        self.owned = False

    def _share(self) -> int:
        """Actors the cluster has room for: one per task-sized share of its CPUs."""
        return max(1, int(self.ray.cluster_resources().get("CPU", 1) // self.threads))

    def run(self, folders: list[RunFolder]) -> Iterator[tuple[str, RunFolder, object]]:
        scheduler = _Scheduler(self, folders)
        try:
            yield from scheduler.events()
        finally:
            scheduler.close()

    def _wait(self, refs: list, timeout: float) -> tuple[list, list]:
        """Every result that is in once the first is (or the timeout passes)."""
        ready, rest = self.ray.wait(refs, num_returns=1, timeout=timeout)
        if ready and rest:
            ready += self.ray.wait(rest, num_returns=len(rest), timeout=0)[0]
        return ready, rest

    def _result(self, call: _Call) -> tuple[str, Any]:
        ray = self.ray
        try:
            kind, payload = ray.get(call.ref)
        except ray.exceptions.RayTaskError as exc:  # the call body catches everything: a bug, not a data error
            return "fatal", str(exc).splitlines()[0]
        except ray.exceptions.RayError as exc:  # its actor's process died, and so did every retry (run() decides)
            return "died", type(exc).__name__
        if kind == "done" and self.ship_data:
            payload.scores = _rescored(call.folder, call.spec, payload)
        return kind, payload

    @staticmethod
    def _lost(call: _Call, reason: str):
        """The failed row of a pair whose call gave no result: scored at its initial guess, as the local pool does
        (the pair read again here)."""
        _, started = load_scored_pair(call.folder.plan.split, call.folder.plan.opts.recipe.seed, call.spec)
        return score_failure(started, reason)


def _rescored(folder: RunFolder, spec, result) -> dict[str, Any]:
    """A shipped pair's scores: the worker's, with the columns it left NULL (the metrics that read the dataset,
    e.g. 3DMatch's gt.info, which a worker without the data cannot) scored here with the driver's dataset."""
    from ..metrics.contract import ScoredPair, score_pair

    s = result.scores
    here = score_pair(ScoredPair(result.pair_id, result.T_est, result.T_gt, result.T_init, result.status == "ok",
                                 s.get("time_s", float("nan")), s.get("mem_mb", float("nan")), spec,
                                 folder.plan.split.dataset))
    return {**here, **{k: v for k, v in s.items() if v is not None}}


class _Scheduler:
    """One :meth:`RayEngine.run`: the cells' pairs queued in cell order, handed to the least busy actors (at most
    ``CALLS_PER_ACTOR`` each), their results collected as they come, and the actors past a deadline replaced.

    A cell's method is built once per actor (a call of its own, under the startup limit). A pair whose retries
    were spent on an actor that died runs once more alone; one that dies alone too is a failed pair. A cell whose
    build fails twice, or cannot start anywhere twice, fails whole (its finished rows are kept)."""

    def __init__(self, engine: RayEngine, folders: list[RunFolder]):
        self.engine, self.ray = engine, engine.ray
        self.queue = deque((folder, spec) for folder in folders for spec in folder.todo)  # in cell order
        self.keys = {id(f): hashlib.sha256(repr((f.plan.opts.recipe, f.plan.opts.threads)).encode()).hexdigest()[:16]
                     for f in folders}
        self.started: set[int] = set()
        self.failed: set[int] = set()
        self.build_misses: dict[int, int] = {}  # cell -> actors on which building its method ran out of time
        self.build_deaths: dict[int, int] = {}  # cell -> times its build's retries were spent (maybe beside a killer)
        self.alone: set[tuple[int, str]] = set()  # (cell, pair) to run alone: its retries were spent beside another
        self.actors: list[_Actor] = []
        self.owner: dict[Any, _Actor] = {}  # in-flight ref -> the actor it runs on
        self.resized_at = -RESIZE_EVERY_S

    def events(self) -> Iterator[tuple[str, RunFolder, object]]:
        while self.queue or self.owner:
            self._resize()
            yield from self._hand_out()
            if not self.owner:
                continue
            yield from self._collect()
            yield from self._expire()

    def close(self) -> None:
        for actor in list(self.actors):
            self._retire(actor)

    def _resize(self) -> None:
        """Follow the cluster as it grows (or shrinks: an actor that cannot start is replaced, see _expire)."""
        now = time.monotonic()
        if now - self.resized_at > RESIZE_EVERY_S:
            self.resized_at = now
            for _ in range(self.engine._share() - len(self.actors)):
                self.actors.append(_Actor(self.engine.actor_class.remote(self.engine.threads)))

    def _hand_out(self) -> Iterator[tuple[str, RunFolder, object]]:
        for actor in sorted(self.actors, key=_Actor.pairs):  # the least busy first
            while self.queue and actor.room() > 0:
                folder, spec = self.queue[0]
                solo = (id(folder), spec.pair_id) in self.alone
                if solo and actor.calls:  # it waits for an idle actor, and what is behind it too
                    break
                self.queue.popleft()
                if id(folder) in self.failed:
                    continue
                if id(folder) not in self.started:
                    self.started.add(id(folder))
                    yield "start", folder, None
                self._submit(actor, folder, spec, solo)

    def _collect(self) -> Iterator[tuple[str, RunFolder, object]]:
        timeout = max(0.0, min(a.deadline() for a in self.actors if a.calls) - time.monotonic())
        ready, _ = self.engine._wait(list(self.owner), min(timeout, RESIZE_EVERY_S))
        for ref in ready:
            actor = self.owner.pop(ref, None)
            if actor is None:
                continue
            at = next(i for i, c in enumerate(actor.calls) if c.ref == ref)
            call = actor.calls.pop(at)
            if at == 0:  # the actor takes up its next call now
                actor.head_since = time.monotonic()
            if id(call.folder) in self.failed:
                continue
            kind, payload = self.engine._result(call)
            if kind == "died" and call.builds:  # its pairs were spent beside it: they are run again
                self.build_deaths[id(call.folder)] = times = self.build_deaths.get(id(call.folder), 0) + 1
                actor.built.discard(self.keys[id(call.folder)])
                if times >= 2:
                    yield from self._fail(call.folder, f"a Ray worker process died while building the method "
                                                       f"({payload}), also in {MAX_RETRIES} retries, twice")
            elif kind == "died" and not call.alone:  # once more, alone
                self.alone.add((id(call.folder), call.spec.pair_id))
                self.queue.appendleft((call.folder, call.spec))
            elif kind == "died":
                yield "row", call.folder, self.engine._lost(
                    call, f"worker process died ({payload}), also in {MAX_RETRIES} retries")
            elif kind == "fatal":
                yield from self._fail(call.folder, payload)
            elif not call.builds:
                yield "row", call.folder, payload

    def _expire(self) -> Iterator[tuple[str, RunFolder, object]]:
        """Replace every actor whose first call is past its deadline; that call is lost, the rest queued again."""
        now = time.monotonic()
        for actor in [a for a in self.actors if a.calls and now > a.deadline()]:
            if actor not in self.actors:  # retired meanwhile, with a cell that failed
                continue
            head, *rest = self._retire(actor)
            self.resized_at = -RESIZE_EVERY_S  # a replacement, where the cluster has room
            self._requeue(rest)
            if id(head.folder) in self.failed:
                continue
            if head.builds:  # no room for the actor on the cluster, or a method too slow to build
                self.build_misses[id(head.folder)] = misses = self.build_misses.get(id(head.folder), 0) + 1
                if misses >= 2:
                    yield from self._fail(head.folder, f"no Ray worker started and built the method within "
                                                       f"{STARTUP_TIMEOUT_S:g} s (tried on {misses})")
                continue
            timeout_s = head.folder.plan.opts.timeout_s
            yield "row", head.folder, self.engine._lost(head, f"timeout: no result after {timeout_s:g} s")

    def _push(self, actor: _Actor, call: _Call) -> None:
        if not actor.calls:
            actor.head_since = time.monotonic()
        actor.calls.append(call)
        self.owner[call.ref] = actor

    def _submit(self, actor: _Actor, folder: RunFolder, spec, solo: bool = False) -> None:
        opts = folder.plan.opts
        key = self.keys[id(folder)]
        if key not in actor.built:  # a call of its own, under the startup limit (the first also starts the actor)
            actor.built.add(key)
            self._push(actor, _Call(actor.handle.prepare.remote(key, opts.recipe, opts.threads), folder,
                                    limit_s=STARTUP_TIMEOUT_S))
        clouds = folder.plan.split.load_clouds(spec) if self.engine.ship_data else None
        self._push(actor, _Call(actor.handle.evaluate.remote(key, opts.recipe, opts.threads, spec, clouds), folder,
                                spec, opts.timeout_s, solo))

    def _retire(self, actor: _Actor) -> list[_Call]:
        """Kill an actor (its process too) and hand back the calls it had not answered."""
        self.actors.remove(actor)
        for call in actor.calls:
            self.owner.pop(call.ref, None)
        try:
            self.ray.kill(actor.handle, no_restart=True)
        except Exception:  # noqa: BLE001 - Ray is already gone (an interrupted sweep): nothing left to kill
            pass
        return actor.calls

    def _requeue(self, calls: list[_Call]) -> None:
        self.queue.extendleft((c.folder, c.spec) for c in reversed(calls)
                              if not c.builds and id(c.folder) not in self.failed)

    def _fail(self, folder: RunFolder, message: str) -> Iterator[tuple[str, RunFolder, object]]:
        """Fail a cell; the actors with its calls queued are replaced (nothing waits on a failed cell)."""
        if id(folder) in self.failed:
            return
        self.failed.add(id(folder))
        yield "failed", folder, message
        for actor in [a for a in self.actors if any(c.folder is folder for c in a.calls)]:
            self._requeue(self._retire(actor))
            self.resized_at = -RESIZE_EVERY_S
