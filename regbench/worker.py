"""What a worker process does with one pair: read it, perturb it, register it, score it.

Everything here runs inside the pool's child processes (and in-process for tests). Only the registration call
is timed and measured; reading and perturbing the scans are not part of a method's cost.
"""

from __future__ import annotations

import os
import random
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import config as cfg
from . import se3
from .errors import RegbenchError
from .failures import METHOD
from .metrics import pair_errors

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "TBB_NUM_THREADS")


@dataclass
class WorkerInit:
    """Everything a worker needs to rebuild the method and split on its own (sent once, at start)."""

    method: str
    method_overrides: dict[str, str]
    split: str
    split_overrides: dict[str, str]
    seed: int
    threads: int = 1
    perturb: list[str] = field(default_factory=list)
    plugins: list[str] = field(default_factory=list)
    data_root: str | None = None
    max_memory_gb: float | None = None  # address space a worker may add after start-up (lifeline.limit_memory)


def limit_threads(threads: int) -> None:
    """Cap native thread pools; must run before the native libraries are imported to take full effect."""
    for var in THREAD_VARS:
        os.environ[var] = str(threads)


def build_method(name: str, overrides: dict[str, str], threads: int = 1):
    from .registry import methods

    cls = methods.get(name)
    config = cfg.build(cls.Config, overrides, what=f"{name} option")
    try:
        return cls(config, threads=threads)
    except RegbenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - a plugin's bug in __init__: one line that names the method
        raise RegbenchError(f"method {name!r} failed to start: {type(exc).__name__}: {exc}") from None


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
    """Builds the method and split once, then evaluates pairs one by one."""

    def __init__(self, init: WorkerInit):
        from .datasets.split import Split
        from .registry import load_plugin_file

        limit_threads(init.threads)
        for plugin in init.plugins:
            load_plugin_file(plugin)
        self.init = init
        self.method = build_method(init.method, init.method_overrides, init.threads)
        self.method.warm_up()
        self.split = Split(init.split, init.split_overrides, Path(init.data_root) if init.data_root else None,
                           init.perturb)
        self._torch_threads(init.threads)

    @property
    def device(self) -> str:
        return method_device(self.method)

    @staticmethod
    def _torch_threads(threads: int) -> None:
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(threads)

    def evaluate(self, spec, on_started=None) -> dict[str, Any]:
        """Score one pair. Data errors propagate (the run stops with a clear message); anything the method
        does wrong (raises, returns a non-finite or non-rigid T) becomes a failed pair."""
        from .datasets.split import pair_seed

        seq = pair_seed(self.init.seed, spec.pair_id)
        data_seq, method_seq = seq.spawn(2)
        pair = self.split.load_pair(spec, np.random.default_rng(data_seq))
        row: dict[str, Any] = {"pair_id": spec.pair_id, "idx": spec.index, "gt_provenance": pair.gt_provenance,
                               "meta": pair.meta, **_flat(pair.T_gt, "gt")}
        if on_started is not None:
            on_started({**row, **_flat(pair.T_init, "est")})
        # Methods that use global random state get a stream of their own per pair.
        method_seed = int(method_seq.generate_state(1)[0])
        random.seed(method_seed)
        np.random.seed(method_seed)
        if "torch" in sys.modules:
            sys.modules["torch"].manual_seed(method_seed)
        source = se3.apply(pair.T_init, pair.source.points) if not np.allclose(pair.T_init, np.eye(4)) \
            else pair.source.points
        T, status, error, info = pair.T_init, "ok", None, {}
        elapsed = mem = float("nan")
        try:
            with _PeakMemory(self.device) as peak:
                start = time.perf_counter()
                estimate = self.method.register(source, pair.target.points)
            elapsed = time.perf_counter() - start  # after the block: CUDA work is synchronised by then
            mem = peak.mb
            T = se3.check_rigid(estimate.T) @ pair.T_init
            info = _json_safe(estimate.info)
        except Exception as exc:  # noqa: BLE001 - a method's failure is data for the report
            status, error = "failed", f"{type(exc).__name__}: {exc}"[:2000]
            T = pair.T_init
            info = {"traceback": traceback.format_exc(limit=-3)[-1500:]}
        errors = pair_errors(T, pair.T_gt)
        row.update(status=status, error=error, failure=METHOD if status == "failed" else None, time_s=elapsed, mem_mb=mem, info=info, finished_at=time.time(),
                   indoor_err_m2=self._indoor_error(spec, T, pair.T_gt),
                   **_flat(T, "est"), **{k: float(v) for k, v in errors.items()})
        return row

    def _indoor_error(self, spec, T: np.ndarray, T_gt: np.ndarray) -> float | None:
        """The 3DMatch covariance error of the scored T, for datasets that give each pair a gt.info covariance."""
        covariance = getattr(self.split.dataset, "covariance", None)
        if covariance is None:
            return None
        from .errors import DataError
        from .metrics_indoor import covariance_error

        try:
            sigma = covariance(spec.seq, spec.target_frame, spec.source_frame)
        except DataError:  # no gt.info entry for this pair: it is simply not part of the indoor recall
            return None
        return covariance_error(T, T_gt, sigma)


def method_device(method) -> str:
    """Where a method computes: its config's ``device`` where it has one (learned methods), else the CPU."""
    return str(getattr(method.config, "device", "cpu") or "cpu")


def _json_safe(info: dict[str, Any]) -> dict[str, Any]:
    """A method's facts as plain JSON values: anything else would fail to cross the pipe and kill the worker."""
    import json

    if not isinstance(info, dict):
        raise TypeError(f"Estimate.info must be a dict, got {type(info).__name__}")
    return json.loads(json.dumps(info, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def score_failure(started: dict[str, Any], error: str, failure: str = METHOD) -> dict[str, Any]:
    """A failed row for a pair whose worker died or timed out: scored at its initial guess. ``failure`` is the
    kind (failures.py): the method's doing, or the machine's."""
    T_gt = se3.from_3x4_row([started[f"gt_{k}"] for k in range(12)])
    T_init = se3.from_3x4_row([started[f"est_{k}"] for k in range(12)])
    errors = pair_errors(T_init, T_gt)
    return {**started, "status": "failed", "error": error, "failure": failure, "time_s": float("nan"), "mem_mb": float("nan"),
            "info": {}, "finished_at": time.time(), **{k: float(v) for k, v in errors.items()}}


def _flat(T: np.ndarray, prefix: str) -> dict[str, float]:
    return {f"{prefix}_{k}": v for k, v in enumerate(se3.to_3x4_row(T))}
