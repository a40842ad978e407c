"""(method, split) -> a run folder: resolve, prepare, schedule the pairs not done yet, store, summarise.

    run_dir/results.sqlite   the store (one row per pair; the source of truth)
    run_dir/pairs.csv        every pair: est_0..est_11, gt_0..gt_11 (3x4 row-major), errors, time, status
    run_dir/summary.json     run metadata + aggregated metrics (both conventions, both recall presets)
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import config as cfg
from .environment import describe_environment
from .errors import RegbenchError
from .failures import to_rerun
from .limits import check_seed
from .runfolder import OwnerLock, check_same_data, pair_fingerprints, remove_temporaries, warn_changed_threads
from .store import COLUMNS, Store, pairs_provenance
from .worker import WorkerInit, build_method

DEFAULT_RUNS_DIR = Path("runs")


@dataclass
class RunOptions:
    """One ``regbench run`` invocation."""

    method: str
    split: str
    seed: int = 0
    limit: int | None = None
    workers: int = 1
    threads: int = 1
    timeout_s: float = 600.0
    out: Path | None = None
    resume: bool = False
    method_overrides: dict[str, str] = field(default_factory=dict)
    split_overrides: dict[str, str] = field(default_factory=dict)
    perturb: list[str] = field(default_factory=list)
    plugins: list[str] = field(default_factory=list)
    data_root: str | None = None
    command: list[str] = field(default_factory=list)
    retry_failed: bool = False  # with resume: rerun every failed pair, not only the machine's failures
    max_memory_gb: float | None = None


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
    def advance(self, row: dict[str, Any]) -> None: ...
    def refining(self, done: int, total: int) -> None: ...


def run(opts: RunOptions, progress: Progress | None = None) -> RunResult:
    """Run a method over a split; an existing run folder is continued only with ``resume``."""
    from .datasets.split import Split
    from .registry import load_plugin_file

    progress = progress or Progress()
    for plugin in opts.plugins:
        load_plugin_file(plugin)
    method = build_method(opts.method, opts.method_overrides, opts.threads)  # validates -o before any work
    split = Split(opts.split, opts.split_overrides, Path(opts.data_root) if opts.data_root else None, opts.perturb)
    if opts.limit is not None and opts.limit < 1:
        raise RegbenchError(f"--limit must be >= 1, got {opts.limit}")
    check_seed(opts.seed)

    identity = {"method": opts.method, "method_config": cfg.as_dict(method.config), "split": split.resolved(),
                "seed": opts.seed}
    fingerprint = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]
    run_dir = Path(opts.out) if opts.out else \
        DEFAULT_RUNS_DIR / f"{opts.method}_{split.name}_seed{opts.seed}_{fingerprint[:6]}"
    pool = _pool(opts)  # validates --workers / --timeout before the run folder is made
    new_folder = not run_dir.exists()
    owner = OwnerLock(run_dir)  # one writer per run folder, released by the kernel however this process ends
    store = None
    try:
        remove_temporaries(run_dir)
        store = _open_store(run_dir, fingerprint, opts.resume)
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
        for row in pool.imap(todo):
            store.add({**row, "data_hash": data[row["pair_id"]]})
            progress.advance(row)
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

    session = {"command": opts.command, "limit": opts.limit, "workers": opts.workers, "threads": opts.threads,
               "timeout_s": opts.timeout_s, "max_memory_gb": opts.max_memory_gb, "data_root": opts.data_root,
               "pairs_done_before": len(store.done_ids()), "failed_pairs_retried": retried,
               **describe_environment(opts.threads, method_device(method))}
    before = store.read_meta().get("sessions", [])
    if store.done_ids():
        warn_changed_threads(run_dir, before, opts.threads)
    sessions = before + [session]
    return {"run_id": run_dir.name, "fingerprint": fingerprint, **identity, "split": split.name,
            "split_config": split.resolved(), "split_description": split.description,
            "gt_provenance": split.gt_provenance, "method_description": type(method).description,
            **session, "sessions": sessions}


def _has_pairs(run_dir: Path) -> bool:
    if not (run_dir / "results.sqlite").is_file():
        return False
    with Store(run_dir) as store:
        return bool(store.done_ids())


def _open_store(run_dir: Path, fingerprint: str, resume: bool) -> Store:
    existing = (run_dir / "results.sqlite").is_file()
    store = Store(run_dir)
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

    init = WorkerInit(opts.method, opts.method_overrides, opts.split, opts.split_overrides, opts.seed, opts.threads,
                      opts.perturb, [str(Path(p).resolve()) for p in opts.plugins], opts.data_root)
    init.max_memory_gb = opts.max_memory_gb
    return LocalPool(init, workers=opts.workers, timeout_s=opts.timeout_s)


def write_outputs(run_dir: Path) -> dict[str, Any]:
    """(Re)write pairs.csv and summary.json from the store; returns the summary."""
    from .metrics import THRESHOLD_PRESETS, PAIR_COLUMNS, summarize
    from .metrics_indoor import summarize_stored

    with Store(run_dir) as store:
        meta, rows = store.read_meta(), store.rows()
    first = ["pair_id"] + [f"est_{k}" for k in range(12)] + [f"gt_{k}" for k in range(12)] + \
        ["rte_m", "rre_deg", "time_s", "status"]
    order = first + [c for c in COLUMNS if c not in first]
    position = [COLUMNS.index(c) for c in order]
    tmp_csv = Path(run_dir) / f"pairs.csv.tmp{os.getpid()}"
    with open(tmp_csv, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(order)
        writer.writerows([row[k] for k in position] for row in rows)
    os.replace(tmp_csv, Path(run_dir) / "pairs.csv")
    column = {name: [row[k] for row in rows] for k, name in enumerate(COLUMNS)}
    # What the pairs say wins over what the split said: a perturbation (se3) can replace the ground truth.
    provenance = pairs_provenance(column["gt_provenance"], meta.get("gt_provenance", "unknown"))
    if provenance != meta.get("gt_provenance"):
        meta["gt_provenance"] = provenance
        with Store(run_dir) as store:
            store.write_meta({"gt_provenance": meta["gt_provenance"]})
    as_float = lambda name: np.array(column[name], dtype=float)  # noqa: E731 - NULL becomes NaN
    errors = {c: as_float(c) for c in PAIR_COLUMNS}
    ok = np.array([status == "ok" for status in column["status"]], dtype=bool)
    metrics = {name: summarize(errors, ok, as_float("time_s"), as_float("mem_mb"), thresholds)
               for name, thresholds in THRESHOLD_PRESETS.items()}
    indoor = summarize_stored(column["pair_id"], as_float("indoor_err_m2"), ~ok)
    if indoor is not None:
        metrics["indoor"] = indoor
    summary = {"meta": meta, "metrics": metrics}
    tmp = Path(run_dir) / f"summary.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps(summary, indent=2, default=str, allow_nan=True))
    os.replace(tmp, Path(run_dir) / "summary.json")
    return summary
