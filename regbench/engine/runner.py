"""(method, split) -> a run folder: resolve, prepare, schedule the pairs not done yet, store, summarise.

    run_dir/results.sqlite   the store (one row per pair; the source of truth)
    run_dir/pairs.csv        every pair: est_0..est_11, gt_0..gt_11 (3x4 row-major), errors, time, status
    run_dir/summary.json     run metadata + aggregated metrics (both conventions, both recall presets)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DataWarning, RegbenchError
from ..limits import check_seed
from ..recipe import Recipe
from ..runs.folder import OwnerLock, Progress, RunFolder, RunResult, complete_result, stored_ids
from ..runs.labels import check_label
from ..runs.places import check_run_place

DEFAULT_RUNS_DIR = Path("runs")


@dataclass(frozen=True)
class RunOptions:
    """One ``regbench run`` invocation: the recipe (what decides the numbers) and how to execute it.
    The counts are checked by the caller (the CLI words the errors); ``run`` refuses nonsense with ValueError."""

    recipe: Recipe
    limit: int | None = None
    workers: int = 1
    threads: int = 1
    timeout_s: float = 600.0
    out: Path | None = None
    resume: bool = False
    command: tuple[str, ...] = field(default=())
    retry_failed: bool = False  # with resume: rerun every failed pair, not only the machine's failures
    max_memory_gb: float | None = None  # per worker, beyond its start-up size (lifeline.limit_memory)

    @classmethod
    def make(cls, method: str, split: str, *, seed: int = 0, method_overrides=None, split_overrides=None,
             perturb=(), plugins=(), data_root: str | None = None, label: str | None = None,
             **execution: Any) -> RunOptions:
        """Options from the recipe's fields and the execution's, by keyword (for scripts and tests)."""
        recipe = Recipe(method, method_overrides or {}, split, split_overrides or {}, seed, tuple(perturb),
                        tuple(plugins), data_root, label)
        return cls(recipe, **execution)


@dataclass
class RunPlan:
    """A run resolved but not started: its method, split, identity and folder (validation only, no data read)."""

    opts: RunOptions
    method: Any
    split: Any
    identity: dict[str, Any]
    fingerprint: str
    run_dir: Path

    @property
    def device(self) -> str:
        """Where the method computes (recorded with each session of the run)."""
        from .worker import method_device

        return method_device(self.method)


def plan_run(opts: RunOptions, runs_dir: Path = DEFAULT_RUNS_DIR) -> RunPlan:
    """Build the recipe's method and split (validating every option) and name the run: the recipe's fingerprint
    is its identity, the folder ``runs_dir/METHOD_SPLIT_seedS_HASH`` unless ``opts.out`` names one."""
    _check_counts(opts)
    recipe = opts.recipe
    if recipe.label is not None:
        check_label(recipe.label)  # a table row: one printable line
    method = recipe.build_method(opts.threads)  # loads the plugins; validates -o before any work
    _warn_untrained(method)
    split = recipe.build_split()
    note = method.training_data_note(split) if hasattr(method, "training_data_note") else None
    if note:  # weights of another simulated world than the split's
        warnings.warn(note, DataWarning, stacklevel=2)
    fingerprint, identity = recipe.fingerprint(method, split)
    run_dir = Path(opts.out) if opts.out else \
        Path(runs_dir) / f"{recipe.method}_{split.name}_seed{recipe.seed}_{fingerprint[:6]}"
    return RunPlan(opts, method, split, identity, fingerprint, run_dir)


def run(opts: RunOptions, progress: Progress | None = None) -> RunResult:
    """Run a method over a split; an existing run folder is continued only with ``resume``."""
    _check_counts(opts)
    pool = _pool(opts)
    # the workers (or the fork server they are forked from) import their libraries and build the method and the
    # split while this process resolves the run and prepares the data
    pool.start(at_most=opts.limit, background=True)
    folder = None
    try:
        plan = plan_run(opts)
        stored = _check_resume(plan)
        folder = RunFolder(plan, progress)
        if stored and not folder.todo:  # nothing left to evaluate: the run is complete, rerun or resumed
            pool.close()
            return complete_result(plan.run_dir, len(folder.specs))
        if stored and not opts.resume:
            raise RegbenchError(f"{plan.run_dir} already holds {stored} of its {len(folder.specs)} pairs: add "
                                f"--resume to continue it, or choose another --out")
        folder.begin()
        for result in pool.imap(folder.todo):
            folder.add(result)
    except BaseException:
        pool.close()
        if folder is not None:
            folder.abort()
        raise
    pool.close()
    return folder.finish()


def _warn_untrained(method) -> None:
    """A learned method that will run at its random initialisation says so before the first pair (its rows are
    marked "(untrained)" in every report)."""
    reason = getattr(method, "untrained_reason", lambda: None)()
    if reason:
        warnings.warn(f"{method.name} runs with random (untrained) weights: {reason}; its errors measure an "
                      f"untrained network. Give trained weights with -o checkpoint=PATH (regbench train), or "
                      f"-o checkpoint=random to say that is intended", DataWarning, stacklevel=2)


def _check_counts(opts: RunOptions) -> None:
    if opts.workers < 1 or opts.threads < 1 or not opts.timeout_s > 0 or (opts.limit is not None and opts.limit < 1):
        raise ValueError(f"run needs workers, threads, limit >= 1 and timeout_s > 0: {opts}")
    check_seed(opts.recipe.seed)


def _check_resume(plan: RunPlan) -> int:
    """How many pairs the run folder holds already (a folder in use is refused first, naming its owner)."""
    check_run_place(plan.run_dir)
    if plan.run_dir.is_dir():
        OwnerLock(plan.run_dir).release()
    return len(stored_ids(plan.run_dir, plan.fingerprint))


def _pool(opts: RunOptions):
    from .pool import LocalPool

    return LocalPool(opts.recipe, threads=opts.threads, workers=opts.workers, timeout_s=opts.timeout_s,
                     max_memory_gb=opts.max_memory_gb)


