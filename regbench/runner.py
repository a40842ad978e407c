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


def run(opts: RunOptions, progress: Progress | None = None) -> RunResult:
    """Run a method over a split; an existing run folder is continued only with ``resume``."""
    from .metric import active_metrics

    if opts.workers < 1 or opts.threads < 1 or not opts.timeout_s > 0 or (opts.limit is not None and opts.limit < 1):
        raise ValueError(f"run needs workers, threads, limit >= 1 and timeout_s > 0: {opts}")
    check_seed(opts.recipe.seed)
    progress = progress or Progress()
    recipe = opts.recipe
    if recipe.label is not None:
        check_label(recipe.label)  # a table row: one printable line
    method = recipe.build_method(opts.threads)  # loads the plugins; validates -o before any work
    split = recipe.build_split()
    fingerprint, identity = recipe.fingerprint(method, split)
    run_dir = Path(opts.out) if opts.out else \
        DEFAULT_RUNS_DIR / f"{recipe.method}_{split.name}_seed{recipe.seed}_{fingerprint[:6]}"
    pool = _pool(opts)
    new_folder = not run_dir.exists()
    owner = OwnerLock(run_dir)  # one writer per run folder, released by the kernel however this process ends
    store = None
    try:
        remove_temporaries(run_dir)
        store = _open_store(run_dir, fingerprint, opts.resume, _metric_columns(active_metrics()))
        pool.start(at_most=opts.limit)  # workers import their libraries while the data is prepared
        split.dataset.prepare(progress.preparing)
        # the limit goes in first so that ICP ground-truth refinement (when the split asks) covers only those pairs
        specs = _unique(split.pairs(progress.refining, limit=opts.limit), split.name)
        data = pair_fingerprints(split.dataset, specs)
        outcomes = store.outcomes()
        check_same_data(run_dir, {o[0]: o[4] for o in outcomes}, data)
        rerun = to_rerun([o[:4] for o in outcomes], opts.retry_failed)
        done = {o[0] for o in outcomes} - rerun
        todo = [s for s in specs if s.pair_id not in done]
        store.write_meta(_meta(store, opts, run_dir, fingerprint, identity, split, method,
                               retried=sum(s.pair_id in rerun for s in todo)))
        progress.start(len(specs), len(specs) - len(todo))
        for result in pool.imap(todo):
            result.data_hash = data[result.pair_id]
            store.add(result)
            progress.advance(result)
    except BaseException:
        pool.close()
        if store is not None:
            store.close()
        if new_folder and not _has_pairs(run_dir):  # a run that stored nothing leaves nothing behind
            shutil.rmtree(run_dir, ignore_errors=True)
        owner.release()
        raise
    pool.close()
    store.close()
    try:
        summary = write_outputs(run_dir)
    finally:
        owner.release()
    return RunResult(run_dir, summary, len(todo), len(specs) - len(todo))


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


def _meta(store: Store, opts: RunOptions, run_dir: Path, fingerprint: str, identity: dict, split, method,
          retried: int = 0) -> dict:
    """The run's metadata. Each invocation (the first and every --resume) is kept in ``sessions``, so a resumed
    run still says which versions, threads and revision produced which pairs (and a change of threads is said)."""
    from .worker import method_device

    session = {"command": list(opts.command), "limit": opts.limit, "workers": opts.workers, "threads": opts.threads,
               "timeout_s": opts.timeout_s, "max_memory_gb": opts.max_memory_gb, "data_root": opts.recipe.data_root,
               "pairs_done_before": len(store.done_ids()), "failed_pairs_retried": retried,
               **describe_environment(opts.threads, method_device(method))}
    before = store.read_meta().get("sessions", [])
    if store.done_ids():
        warn_changed_threads(run_dir, before, opts.threads)
    sessions = before + [session]
    # absent, not null, in unlabelled runs (a resume without --label keeps the stored one)
    label = {LABEL_KEY: check_label(opts.recipe.label)} if opts.recipe.label else {}
    return {"run_id": run_dir.name, "fingerprint": fingerprint, **identity, "split": split.name, **label,
            "split_config": split.resolved(), "split_description": split.description,
            "gt_provenance": split.gt_provenance, "method_description": type(method).description,
            **session, "sessions": sessions}


def _has_pairs(run_dir: Path) -> bool:
    if not (run_dir / "results.sqlite").is_file():
        return False
    with Store(run_dir) as store:
        return bool(store.done_ids())


def _open_store(run_dir: Path, fingerprint: str, resume: bool, metric_columns: tuple[str, ...]) -> Store:
    existing = (run_dir / "results.sqlite").is_file()
    store = Store(run_dir, metric_columns)
    if existing:
        meta, n = store.read_meta(), len(store.done_ids())
        if meta.get("fingerprint", fingerprint) != fingerprint:
            store.close()
            raise RegbenchError(f"{run_dir} holds a run with another method, split, config or seed; "
                                f"choose another --out")
        if n and not resume:
            store.close()
            raise RegbenchError(f"{run_dir} already holds {n} finished pairs: add --resume to continue it, "
                                f"or choose another --out")
    return store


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
