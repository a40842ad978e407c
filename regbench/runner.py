"""(method, split) -> a run folder: resolve, prepare, schedule the pairs not done yet, store, summarise.

    run_dir/results.sqlite   the store (one row per pair; the source of truth)
    run_dir/pairs.csv        every pair: est_0..est_11, gt_0..gt_11 (3x4 row-major), errors, time, status
    run_dir/summary.json     run metadata + aggregated metrics (both conventions, both recall presets)
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .environment import describe_environment
from .errors import RegbenchError
from .failures import to_rerun
from .limits import check_seed
from .recipe import Recipe
from .reports.labels import LABEL_KEY, check_label
from .runfolder import OwnerLock, check_same_data, pair_fingerprints, remove_temporaries, warn_changed_threads
from .store import PairResult, Store, pairs_provenance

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
class RunResult:
    run_dir: Path
    summary: dict[str, Any]
    new_pairs: int
    skipped_pairs: int


class Progress:
    """Callbacks the CLI turns into progress bars; the defaults do nothing."""

    def preparing(self, done: int, total: int) -> None: ...
    def start(self, total: int, already_done: int) -> None: ...
    def advance(self, result: PairResult) -> None: ...
    def refining(self, done: int, total: int) -> None: ...


@dataclass
class RunPlan:
    """A run resolved but not started: its method, split, identity and folder (validation only, no data read)."""

    opts: RunOptions
    method: Any
    split: Any
    identity: dict[str, Any]
    fingerprint: str
    run_dir: Path


def plan_run(opts: RunOptions, runs_dir: Path = DEFAULT_RUNS_DIR) -> RunPlan:
    """Build the recipe's method and split (validating every option) and name the run: the recipe's fingerprint
    is its identity, the folder ``runs_dir/METHOD_SPLIT_seedS_HASH`` unless ``opts.out`` names one."""
    _check_counts(opts)
    recipe = opts.recipe
    if recipe.label is not None:
        check_label(recipe.label)  # a table row: one printable line
    method = recipe.build_method(opts.threads)  # loads the plugins; validates -o before any work
    split = recipe.build_split()
    fingerprint, identity = recipe.fingerprint(method, split)
    run_dir = Path(opts.out) if opts.out else \
        Path(runs_dir) / f"{recipe.method}_{split.name}_seed{recipe.seed}_{fingerprint[:6]}"
    return RunPlan(opts, method, split, identity, fingerprint, run_dir)


class RunFolder:
    """A planned run with its data prepared and its pairs listed: which are stored already (``done``), which
    failed pairs are evaluated again (``rerun``: the machine's failures, or all with ``retry_failed``) and which
    are left (``todo``). :meth:`begin` takes the folder's owner lock and opens the store for writing; this process
    is then its only writer, until :meth:`finish` or :meth:`abort`."""

    def __init__(self, plan: RunPlan, progress: Progress | None = None):
        self.plan, self.progress = plan, progress or Progress()
        self.store: Store | None = None
        self.owner: OwnerLock | None = None
        self.new_folder = not plan.run_dir.exists()
        outcomes = stored_outcomes(plan.run_dir, plan.fingerprint)
        plan.split.dataset.prepare(self.progress.preparing)
        # the limit goes in first so that ICP ground-truth refinement (when the split asks) covers only those pairs
        self.specs = _unique(plan.split.pairs(self.progress.refining, limit=plan.opts.limit), plan.split.name)
        self.data = pair_fingerprints(plan.split.dataset, self.specs)
        self._plan_todo(outcomes)

    def _plan_todo(self, outcomes: list[tuple]) -> None:
        check_same_data(self.plan.run_dir, {o[0]: o[4] for o in outcomes}, self.data)
        self.rerun = to_rerun([o[:4] for o in outcomes], self.plan.opts.retry_failed)
        self.done = {o[0] for o in outcomes} - self.rerun
        self.todo = [s for s in self.specs if s.pair_id not in self.done]

    def begin(self) -> None:
        """Own the folder, open the store, record this session in the run's metadata, start the progress display."""
        from .metric import active_metrics

        self.owner = OwnerLock(self.plan.run_dir)  # released by the kernel however this process ends
        try:
            remove_temporaries(self.plan.run_dir)
            self.store = _open_store(self.plan.run_dir, self.plan.fingerprint, _metric_columns(active_metrics()))
            outcomes = self.store.outcomes()
            if {o[0] for o in outcomes} - self.rerun != self.done:  # another process wrote since the pairs were listed
                raise RegbenchError(f"{self.plan.run_dir} changed while this run was being prepared (another "
                                    f"regbench process?); run the command again")
            self.store.write_meta(_meta(self.store, self.plan, retried=sum(s.pair_id in self.rerun for s in self.todo)))
        except BaseException:
            self.abort()
            raise
        self.progress.start(len(self.specs), len(self.specs) - len(self.todo))

    def add(self, result: PairResult) -> None:
        result.data_hash = self.data[result.pair_id]
        self.store.add(result)
        self.progress.advance(result)

    def abort(self) -> None:
        """Close after an error or Ctrl-C: what was stored stays; a new folder that stored nothing is removed."""
        if self.store is not None:
            self.store.close()
            self.store = None
        if self.new_folder and self.owner is not None and not _has_pairs(self.plan.run_dir):
            shutil.rmtree(self.plan.run_dir, ignore_errors=True)
        self._release()

    def finish(self) -> RunResult:
        if self.store is not None:
            self.store.close()
            self.store = None
        try:
            summary = write_outputs(self.plan.run_dir)
        finally:
            self._release()
        return RunResult(self.plan.run_dir, summary, len(self.todo), len(self.specs) - len(self.todo))

    def _release(self) -> None:
        if self.owner is not None:
            self.owner.release()
            self.owner = None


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
        _check_resume(plan, opts.resume)
        folder = RunFolder(plan, progress)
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


def _check_counts(opts: RunOptions) -> None:
    if opts.workers < 1 or opts.threads < 1 or not opts.timeout_s > 0 or (opts.limit is not None and opts.limit < 1):
        raise ValueError(f"run needs workers, threads, limit >= 1 and timeout_s > 0: {opts}")
    check_seed(opts.recipe.seed)


def _metric_columns(metrics) -> tuple[str, ...]:
    return tuple(dict.fromkeys(c for metric in metrics for c in metric.columns))


def _unique(specs: list, split_name: str) -> list:
    if not specs:
        raise RegbenchError(f"split {split_name!r} has no pairs with these parameters")
    seen: set[str] = set()
    for spec in specs:  # the store keeps one row per pair id: a repeat would abort the run half-way
        if spec.pair_id in seen:
            raise RegbenchError(f"split {split_name!r} lists pair {spec.pair_id} more than once "
                                f"(a repeated line in its pair list?)")
        seen.add(spec.pair_id)
    return specs


def _meta(store: Store, plan: RunPlan, retried: int = 0) -> dict:
    """The run's metadata. Each invocation (the first and every --resume) is kept in ``sessions``, so a resumed
    run still says which versions, threads and revision produced which pairs (and a change of threads is said)."""
    from .worker import method_device

    opts, split = plan.opts, plan.split
    session = {"command": list(opts.command), "limit": opts.limit, "workers": opts.workers, "threads": opts.threads,
               "timeout_s": opts.timeout_s, "max_memory_gb": opts.max_memory_gb, "data_root": opts.recipe.data_root,
               "pairs_done_before": len(store.done_ids()), "failed_pairs_retried": retried,
               **describe_environment(opts.threads, method_device(plan.method))}
    before = store.read_meta().get("sessions", [])
    if store.done_ids():
        warn_changed_threads(plan.run_dir, before, opts.threads)
    sessions = before + [session]
    # absent, not null, in unlabelled runs (a resume without --label keeps the stored one)
    label = {LABEL_KEY: check_label(opts.recipe.label)} if opts.recipe.label else {}
    return {"run_id": plan.run_dir.name, "fingerprint": plan.fingerprint, **plan.identity, "split": split.name,
            **label, "split_config": split.resolved(), "split_overrides": dict(opts.recipe.split_overrides),
            "split_description": split.description,
            "gt_provenance": split.gt_provenance, "method_description": type(plan.method).description,
            **session, "sessions": sessions}


def _has_pairs(run_dir: Path) -> bool:
    if not (run_dir / "results.sqlite").is_file():
        return False
    with Store(run_dir) as store:
        return bool(store.done_ids())


def stored_outcomes(run_dir: Path, fingerprint: str) -> list[tuple]:
    """The stored pairs' (pair_id, status, failure, error, data_hash), read-only (none for a new folder); a
    folder holding another run is an error."""
    if not (Path(run_dir) / "results.sqlite").is_file():
        return []
    with Store(run_dir, read_only=True) as store:
        meta, outcomes = store.read_meta(), store.outcomes()
    if meta.get("fingerprint", fingerprint) != fingerprint:
        raise RegbenchError(f"{run_dir} holds a run with another method, split, config or seed; "
                            f"choose another --out")
    return outcomes


def stored_ids(run_dir: Path, fingerprint: str) -> set[str]:
    """The pair ids already stored in ``run_dir`` (none for a new folder); a folder holding another run is an error."""
    return {o[0] for o in stored_outcomes(run_dir, fingerprint)}


def _open_store(run_dir: Path, fingerprint: str, metric_columns: tuple[str, ...]) -> Store:
    """The store for writing, by its folder's owner (the identity is checked again: the folder is ours now)."""
    store = Store(run_dir, metric_columns)
    if store.read_meta().get("fingerprint", fingerprint) != fingerprint:
        store.close()
        raise RegbenchError(f"{run_dir} holds a run with another method, split, config or seed; choose another --out")
    return store


def _check_resume(plan: RunPlan, resume: bool) -> None:
    if plan.run_dir.is_dir():  # a folder in use is refused first, naming its owner, whatever it holds
        OwnerLock(plan.run_dir).release()
    n = len(stored_ids(plan.run_dir, plan.fingerprint))
    if n and not resume:
        raise RegbenchError(f"{plan.run_dir} already holds {n} finished pairs: add --resume to continue it, "
                            f"or choose another --out")


def _pool(opts: RunOptions):
    from .pool import LocalPool

    return LocalPool(opts.recipe, threads=opts.threads, workers=opts.workers, timeout_s=opts.timeout_s,
                     max_memory_gb=opts.max_memory_gb)


def write_outputs(run_dir: Path) -> dict[str, Any]:
    """(Re)write pairs.csv and summary.json from the store; returns the summary. Every registered metric
    (plugins loaded in this process included) summarises the run."""
    from .metric import summarize_run

    with Store(run_dir) as store:
        meta = store.read_meta()
        rows = store.write_csv(Path(run_dir) / "pairs.csv")
        columns, column = store.run_columns(rows)
    # What the pairs say wins over what the split said: a perturbation (se3) can replace the ground truth.
    provenance = pairs_provenance(column["gt_provenance"], meta.get("gt_provenance", "unknown"))
    if provenance != meta.get("gt_provenance"):
        meta["gt_provenance"] = provenance
        with Store(run_dir) as store:
            store.write_meta({"gt_provenance": meta["gt_provenance"]})
    summary = {"meta": meta, "metrics": summarize_run(columns)}
    tmp = Path(run_dir) / f"summary.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps(summary, indent=2, default=str, allow_nan=True))
    os.replace(tmp, Path(run_dir) / "summary.json")
    return summary
