"""What a worker process does with one pair: read it, perturb it, register it, score it.

Everything here runs inside the pool's child processes (and in-process for tests). Only the registration call
is timed and measured, in two parts: the method's per-pair preprocessing (``Method.prepare``, stored as
``prep_s``) and its forward pass (``time_s``, the paper's compute figure); reading and perturbing the scans
are not part of a method's cost.
"""

from __future__ import annotations

import importlib
import os
import random
import sys
import time
import traceback
import types
from typing import Any

import numpy as np

from .. import se3
from ..errors import DataError
from ..limits import check_facts
from ..methods.base import Method
from ..metrics.contract import ScoredPair, active_metrics, score_pair
from ..recipe import Recipe
from ..runs.failures import DATA, METHOD
from ..runs.store import PairResult
from .prefork import THREAD_VARS


def limit_threads(threads: int) -> None:
    """Cap native thread pools; must run before the native libraries are imported to take full effect."""
    for var in THREAD_VARS:
        os.environ[var] = str(threads)


def pin_cpus(threads: int, slot: int) -> None:
    """Hold this process to ``threads`` of the CPUs it may use (worker ``slot`` takes the next ``threads`` of them,
    round robin). Some native pools size themselves from the CPU affinity and ignore OMP_NUM_THREADS: Open3D's TBB
    ran ICP on every core whatever ``--threads`` said (1.85 cores busy at ``--threads 1`` on a 2-core machine), so
    workers fought over the cores and a result's last digits depended on the machine's core count. Call it in a
    worker process before the native libraries are imported; never in the user's own process."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux: OMP_NUM_THREADS and friends are all there is
        return
    if threads < len(cpus):
        os.sched_setaffinity(0, {cpus[(slot * threads + k) % len(cpus)] for k in range(threads)})


def skip_open3d_viewer_import() -> None:
    """Put a stand-in for open3d's plotly viewer before open3d is imported: open3d's ``__init__`` imports it, and it
    imports dash and plotly, about 0.7 s of each worker's start-up (two thirds of ``import open3d``) for a viewer no
    worker opens. The stand-in loads the real viewer on first use."""
    name = "open3d.visualization.draw_plotly"
    if "open3d" in sys.modules or name in sys.modules:
        return
    stand_in = types.ModuleType(name)

    def forward(attr: str):
        def call(*args, **kwargs):
            if sys.modules.get(name) is stand_in:
                del sys.modules[name]
            return getattr(importlib.import_module(name), attr)(*args, **kwargs)
        return call

    for attr in ("get_plotly_fig", "draw_plotly", "draw_plotly_server"):
        setattr(stand_in, attr, forward(attr))
    sys.modules[name] = stand_in


class _PeakMemory:
    """Peak memory of a block, in MB: on the CPU the growth of this process's resident set (Linux's resettable
    high-water mark, which sees native allocations); on CUDA the peak allocated by torch, as PROTOCOLS.md asks."""

    def __init__(self, device: str = "cpu"):
        self.cuda = device.startswith("cuda")

    def __enter__(self) -> _PeakMemory:
        if self.cuda:
            import torch

            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            self.supported = True
            self.before = 0.0
        else:
            self.supported = _reset_peak()
            self.before = _status_kb("VmRSS")
        return self

    def __exit__(self, *exc) -> None:
        if self.cuda:
            import torch

            torch.cuda.synchronize()  # the time read after this block includes the GPU's work
            self.mb = torch.cuda.max_memory_allocated() / 2**20
        else:
            self.mb = max(0.0, (_status_kb("VmHWM") - self.before) / 1024.0) if self.supported else float("nan")


def _synchronize(device: str) -> None:
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _status_kb(key: str) -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return float(line.split()[1])
    except OSError:
        pass
    return float("nan")


class PairEvaluator:
    """Builds the recipe's method and split once, then evaluates pairs one by one."""

    def __init__(self, recipe: Recipe, threads: int = 1):
        limit_threads(threads)
        skip_open3d_viewer_import()
        self.recipe = recipe
        self.method = recipe.build_method(threads)
        self.method.warm_up()
        self.model_facts = _json_safe(check_facts(self.method.model_facts(), recipe.method))
        self.prepares = type(self.method).prepare is not Method.prepare  # only those report a prep time
        self.split = recipe.build_split()
        self.metrics = active_metrics()
        self._torch_threads(threads)

    @property
    def device(self) -> str:
        return method_device(self.method)

    @staticmethod
    def _torch_threads(threads: int) -> None:
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(threads)

    def evaluate(self, spec, on_started=None) -> PairResult:
        """Score one pair. Data errors propagate (the run stops with a clear message); anything the method
        does wrong (raises, returns a non-finite or non-rigid T) becomes a failed pair. ``on_started(result)``
        is called once the pair is read and perturbed, with the result a lost pair is scored from."""
        missed = missing_result(spec)
        if missed is not None:  # a listed pair whose scans are absent: a miss over the published denominator
            return missed
        pair, result = load_scored_pair(self.split, self.recipe.seed, spec)
        if on_started is not None:
            on_started(result)
        return self.score(spec, pair, result)

    def score(self, spec, pair, result: PairResult, with_dataset: bool = True) -> PairResult:
        """Register a pair loaded by :func:`load_scored_pair` and complete its result (``with_dataset=False``:
        the metrics that read the dataset leave their columns NULL, for the caller to score)."""
        from ..split import pair_streams

        method_seq = pair_streams(self.recipe.seed, spec.pair_id)[1]
        # Methods that use global random state get a stream of their own per pair.
        method_seed = int(method_seq.generate_state(1)[0])
        random.seed(method_seed)
        np.random.seed(method_seed)
        if "torch" in sys.modules:
            sys.modules["torch"].manual_seed(method_seed)
        source = se3.apply(pair.T_init, pair.source.points) if not np.allclose(pair.T_init, np.eye(4)) \
            else pair.source.points
        T, status, error, info = pair.T_init, "ok", None, {}
        elapsed = mem = prep = float("nan")
        unusable = _unusable(pair)
        try:
            if unusable:
                raise DataError(unusable)
            with _PeakMemory(self.device) as peak:
                begin = time.perf_counter()
                prepared = self.method.prepare(source, pair.target.points)
                _synchronize(self.device)
                start = time.perf_counter()
                estimate = self.method.register_prepared(source, pair.target.points, prepared)
            elapsed = time.perf_counter() - start  # the forward pass; CUDA work is synchronised by then
            mem = peak.mb
            T = se3.check_rigid(estimate.T) @ pair.T_init
            info = _json_safe(estimate.info)
            prep = start - begin if self.prepares else float("nan")
        except Exception as exc:  # noqa: BLE001 - a method's failure is data for the report
            status, error = "failed", f"{type(exc).__name__}: {exc}"[:2000]
            T = pair.T_init
            info = {"traceback": traceback.format_exc(limit=-3)[-1500:]}
        scores = score_pair(ScoredPair(spec.pair_id, T, pair.T_gt, pair.T_init, status == "ok", elapsed, mem, spec,
                                       self.split.dataset if with_dataset else None, prep, self.model_facts),
                           self.metrics)
        result.T_est, result.status, result.error, result.info, result.scores = T, status, error, info, scores
        result.failure = (DATA if unusable else METHOD) if status == "failed" else None
        result.finished_at = time.time()
        return result


def _unusable(pair) -> str | None:
    """Why the perturbed pair is not data a method can be given (None: it is), e.g. a crop that kept nothing."""
    for side, cloud in (("source", pair.source), ("target", pair.target)):
        try:
            cloud.validate(f"the perturbed {side} cloud")
        except DataError as exc:
            applied = [p.get("name") for p in pair.meta.get("perturbations", []) if isinstance(p, dict)]
            return f"{exc} (after {', '.join(map(str, applied)) or 'loading'})"
    return None


def missing_result(spec) -> PairResult | None:
    """The result of a listed pair whose scans are absent (never read), or None for a pair to evaluate."""
    missing = getattr(spec, "info", {}).get("missing")
    return _missing_result(spec, missing) if missing else None


def load_scored_pair(split, seed: int, spec, clouds=None):
    """(the pair as the method will see it, its result so far): the scans read (or ``clouds``, the prepared
    source and target an engine shipped), perturbed with the pair's data stream; the result is what a lost pair
    is scored from (its initial guess as the estimate)."""
    from ..split import pair_streams

    data_seq = pair_streams(seed, spec.pair_id)[0]
    pair = split.load_pair(spec, np.random.default_rng(data_seq), clouds)
    result = PairResult(spec.pair_id, spec.index, pair.T_gt, pair.T_init, pair.T_init, status="failed",
                        gt_provenance=pair.gt_provenance, meta=pair.meta)
    return pair, result


def method_device(method) -> str:
    """Where a method computes: its config's ``device`` where it has one (learned methods), else the CPU."""
    return str(getattr(method.config, "device", "cpu") or "cpu")


def _json_safe(info: dict[str, Any]) -> dict[str, Any]:
    """A method's facts as plain JSON values: anything else would fail to cross the pipe and kill the worker."""
    import json

    if not isinstance(info, dict):
        raise TypeError(f"Estimate.info must be a dict, got {type(info).__name__}")
    return json.loads(json.dumps(info, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def score_failure(started: PairResult, error: str, failure: str = METHOD) -> PairResult:
    """A failed result for a pair whose worker died or timed out: scored at its initial guess (in the parent,
    without the dataset: metrics that need it leave their columns NULL). ``failure``: the method's doing or
    the machine's (failures.py)."""
    scores = score_pair(ScoredPair(started.pair_id, started.T_init, started.T_gt, started.T_init, False))
    return PairResult(started.pair_id, started.idx, started.T_gt, started.T_init, started.T_init, "failed", error,
                      started.gt_provenance, scores, {}, started.meta, time.time(), failure=failure)


def _missing_result(spec, why: str) -> PairResult:
    """The failed result of a listed pair whose scans are absent, scored at the identity (its initial guess)
    without the dataset, so that metrics that need it (the indoor error) leave it a miss."""
    eye = np.eye(4)
    scores = score_pair(ScoredPair(spec.pair_id, eye, spec.T_gt, eye, False))
    return PairResult(spec.pair_id, spec.index, spec.T_gt, eye, eye, "failed", f"not evaluated: {why}",
                      spec.gt_provenance, scores, {}, {"missing": why}, time.time())
