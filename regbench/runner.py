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
    label: str | None = None  # how reports name the method (a sweep's label for a config variant); not identity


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
    """Validate ``opts`` and name the run: its identity (method, resolved config, resolved split, seed) hashes into
    the fingerprint, and the folder is ``runs_dir/METHOD_SPLIT_seedS_HASH`` unless ``opts.out`` names one."""
    from .datasets.split import Split
    from .registry import load_plugin_file

    for plugin in opts.plugins:
        load_plugin_file(plugin)
    method = build_method(opts.method, opts.method_overrides, opts.threads)  # validates -o before any work
    split = Split(opts.split, opts.split_overrides, Path(opts.data_root) if opts.data_root else None, opts.perturb)
    if opts.limit is not None and opts.limit < 1:
        raise RegbenchError(f"--limit must be >= 1, got {opts.limit}")
    identity = {"method": opts.method, "method_config": cfg.as_dict(method.config), "split": split.resolved(),
                "seed": opts.seed}
    fingerprint = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]
    run_dir = Path(opts.out) if opts.out else \
        Path(runs_dir) / f"{opts.method}_{split.name}_seed{opts.seed}_{fingerprint[:6]}"
    return RunPlan(opts, method, split, identity, fingerprint, run_dir)


class RunFolder:
    """A planned run with its data prepared and its pairs listed: which are stored already (``done``) and which
    are left (``todo``). :meth:`begin` opens the store for writing; this process is then its only writer."""

    def __init__(self, plan: RunPlan, progress: Progress | None = None):
        self.plan, self.progress = plan, progress or Progress()
        self.store: Store | None = None
        self.new_folder = not plan.run_dir.exists()
        self.done = stored_ids(plan.run_dir, plan.fingerprint)
        plan.split.dataset.prepare(self.progress.preparing)
        # the limit goes in first so that ICP ground-truth refinement (when the split asks) covers only those pairs
        self.specs = _unique(plan.split.pairs(self.progress.refining, limit=plan.opts.limit), plan.split.name)
        self.todo = [s for s in self.specs if s.pair_id not in self.done]

    def begin(self) -> None:
        """Open the store, record this session in the run's metadata and start the progress display."""
        self.store = Store(self.plan.run_dir)
        self.store.write_meta(_meta(self.store, self.plan))
        self.progress.start(len(self.specs), len(self.specs) - len(self.todo))

    def add(self, row: dict[str, Any]) -> None:
        self.store.add(row)
        self.progress.advance(row)

    def abort(self) -> None:
        """Close after an error or Ctrl-C: what was stored stays; a new folder that stored nothing is removed."""
        if self.store is not None:
            self.store.close()
            self.store = None
        if self.new_folder and not _has_pairs(self.plan.run_dir):
            shutil.rmtree(self.plan.run_dir, ignore_errors=True)

    def finish(self) -> RunResult:
        if self.store is not None:
            self.store.close()
            self.store = None
        summary = write_outputs(self.plan.run_dir)
        return RunResult(self.plan.run_dir, summary, len(self.todo), len(self.specs) - len(self.todo))


def run(opts: RunOptions, progress: Progress | None = None) -> RunResult:
    """Run a method over a split; an existing run folder is continued only with ``resume``."""
    pool = _pool(opts)  # validates --workers / --timeout before anything else
    pool.start()  # the workers import their libraries while this process resolves the run and prepares the data
    folder = None
    try:
        plan = plan_run(opts)
        _check_resume(plan, opts.resume)
        folder = RunFolder(plan, progress)
        folder.begin()
        for row in pool.imap(folder.todo):
            folder.add(row)
    except BaseException:
        pool.close()
        if folder is not None:
            folder.abort()
        raise
    pool.close()
    return folder.finish()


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


def _meta(store: Store, plan: RunPlan) -> dict:
    """The run's metadata. Each invocation (the first and every --resume) is kept in ``sessions``, so a resumed
    run still says which versions, threads and revision produced which pairs."""
    from .worker import method_device

    opts, split = plan.opts, plan.split
    session = {"command": opts.command, "limit": opts.limit, "workers": opts.workers, "threads": opts.threads,
               "timeout_s": opts.timeout_s, "data_root": opts.data_root, "pairs_done_before": len(store.done_ids()),
               **describe_environment(opts.threads, method_device(plan.method))}
    sessions = store.read_meta().get("sessions", []) + [session]
    label = {"label": opts.label} if opts.label else {}
    return {"run_id": plan.run_dir.name, "fingerprint": plan.fingerprint, **plan.identity, **label,
            "split": split.name, "split_config": split.resolved(), "split_description": split.description,
            "gt_provenance": split.gt_provenance, "method_description": type(plan.method).description,
            **session, "sessions": sessions}


def _has_pairs(run_dir: Path) -> bool:
    if not (run_dir / "results.sqlite").is_file():
        return False
    with Store(run_dir) as store:
        return bool(store.done_ids())


def stored_ids(run_dir: Path, fingerprint: str) -> set[str]:
    """The pair ids already stored in ``run_dir`` (none for a new folder); a folder holding another run is an error."""
    if not (Path(run_dir) / "results.sqlite").is_file():
        return set()
    with Store(run_dir) as store:
        meta, done = store.read_meta(), store.done_ids()
    if meta.get("fingerprint", fingerprint) != fingerprint:
        raise RegbenchError(f"{run_dir} holds a run with another method, split, config or seed; "
                            f"choose another --out")
    return done


def _check_resume(plan: RunPlan, resume: bool) -> None:
    n = len(stored_ids(plan.run_dir, plan.fingerprint))
    if n and not resume:
        raise RegbenchError(f"{plan.run_dir} already holds {n} finished pairs: add --resume to continue it, "
                            f"or choose another --out")


def worker_init(opts: RunOptions) -> WorkerInit:
    """What a worker process needs to rebuild the run's method and split by itself."""
    return WorkerInit(opts.method, opts.method_overrides, opts.split, opts.split_overrides, opts.seed, opts.threads,
                      opts.perturb, [str(Path(p).resolve()) for p in opts.plugins], opts.data_root)


def _pool(opts: RunOptions):
    from .pool import LocalPool

    return LocalPool(worker_init(opts), workers=opts.workers, timeout_s=opts.timeout_s)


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
