"""What keeps a run folder the evidence of one run: one owner at a time, the data it was computed from, and no
temporaries left behind by an owner that was killed.

- **Owner lock.** ``run_dir/.lock`` is held with ``flock`` by the one process writing the folder. The kernel drops
  the lock when that process dies, however it dies (``kill -9`` included), so a lock can never go stale; a
  second process is refused with the owner's PID.
- **Data fingerprint.** Every stored pair records a hash of what it was computed from (frames, ground truth, and
  the scan files it read: paths, sizes, modification times), so a resume over other data is refused.
- **Temporaries.** Files a killed owner was writing (``pairs.csv.tmpPID``...) are removed by the next owner.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import DataWarning, RegbenchError
from ..files import open_lock
from .environment import describe_environment
from .failures import to_rerun
from .labels import LABEL_KEY, UNTRAINED_KEY, check_label
from .store import PairResult, Store, pairs_provenance
from .summary import write_summary

LOCK_NAME = ".lock"
# what a writer of this folder leaves while it writes: removed by the next owner (the writer is dead by then)
# (regbench.files names them ".NAME.tmpPID"; folders written before it may hold "NAME.tmpPID")
TEMPORARY_GLOBS = tuple(f"{hidden}{name}.tmp*" for name in ("pairs.csv", "summary.json", "results.sqlite")
                        for hidden in (".", ""))


class OwnerLock:
    """Exclusive ownership of a run folder, for as long as this object is open (or this process lives)."""

    def __init__(self, run_dir: Path | str):
        self.run_dir = Path(run_dir)
        self._fd: int | None = None
        path = self.run_dir / LOCK_NAME
        while self._fd is None:
            try:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                fd = open_lock(path)
            except OSError as exc:
                raise RegbenchError(f"cannot use {self.run_dir} as a run folder: {exc.strerror or exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise RegbenchError(f"{self.run_dir} is in use by another regbench process (PID {owner}); wait for "
                                    f"it to finish (or stop it), or choose another --out") from None
            if _same_file(fd, path):
                self._fd = fd
            else:  # the previous owner removed the folder (it stored nothing) after we opened its lock: again
                os.close(fd)
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the last descriptor drops the lock
            self._fd = None

    def __enter__(self) -> OwnerLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def remove_temporaries(run_dir: Path) -> list[Path]:
    """Remove what a killed owner was writing; call only while holding the :class:`OwnerLock`."""
    removed = []
    for pattern in TEMPORARY_GLOBS:
        for path in Path(run_dir).glob(pattern):
            try:
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


def pair_fingerprints(dataset, specs) -> dict[str, str]:
    """What each pair is computed from, as a short hash per pair id: its frames, ground truth and provenance, and
    the scan files it reads (path relative to the dataset root, size, modification time) where the dataset says
    where its scans are (``scan_path``)."""
    scan_path = getattr(dataset, "scan_path", None)
    root = getattr(dataset, "root", None)
    stats: dict[tuple[str, int], Any] = {}

    def scan_facts(seq: str, frame: int) -> Any:
        if scan_path is None:
            return None
        if (seq, frame) not in stats:
            path = Path(scan_path(seq, frame))
            try:
                st = path.stat()
                facts: Any = [st.st_size, st.st_mtime_ns]
            except OSError:
                facts = None
            name = str(path.relative_to(root)) if root is not None and path.is_relative_to(root) else str(path)
            stats[(seq, frame)] = [name, facts]
        return stats[(seq, frame)]

    out = {}
    for spec in specs:
        facts = [spec.pair_id, spec.seq, spec.target_frame, spec.source_frame,
                 [float(v) for v in spec.T_gt.ravel()], spec.gt_provenance,
                 scan_facts(spec.seq, spec.target_frame), scan_facts(spec.seq, spec.source_frame)]
        out[spec.pair_id] = hashlib.sha256(json.dumps(facts).encode()).hexdigest()[:16]
    return out


def check_same_data(run_dir: Path, stored: dict[str, str | None], current: dict[str, str]) -> None:
    """Refuse to resume over other data. ``stored``: pair id -> the fingerprint its row was computed from (None in
    folders written before fingerprints existed: those pairs are resumed unchecked, with a warning)."""
    if not stored:
        return
    unknown = [p for p, h in stored.items() if h is None]
    if unknown:
        warnings.warn(f"{run_dir}: {len(unknown)} stored pairs predate data fingerprints, so the data they were "
                      f"computed from cannot be checked against this run's; new pairs record it", DataWarning,
                      stacklevel=2)
    if not set(stored) & set(current):
        raise RegbenchError(f"{run_dir} holds none of this run's pairs: it was run over other data (another "
                            f"--data-root or pair list?); resume with the data it was run on, or choose another --out")
    changed = sorted(p for p, h in stored.items() if h is not None and p in current and current[p] != h)
    if changed:
        raise RegbenchError(f"{run_dir}: {len(changed)} stored pairs (e.g. {changed[0]}) were computed from other "
                            f"data (other ground truth, or scan files of another size or modification time: another "
                            f"--data-root, or rewritten scans?); resume with the data it was run on, or choose "
                            f"another --out")


def warn_changed_threads(run_dir: Path, sessions: list[dict[str, Any]], threads: int) -> None:
    before = sorted({s.get("threads") for s in sessions if s.get("threads") is not None})
    if before and before != [threads]:
        warnings.warn(f"{run_dir}: earlier pairs were computed with --threads {', '.join(map(str, before))}, these "
                      f"with --threads {threads}; methods whose results depend on their thread count may differ "
                      f"(each session's threads are recorded)", DataWarning, stacklevel=2)


@dataclass
class RunResult:
    run_dir: Path
    summary: dict[str, Any]
    new_pairs: int
    skipped_pairs: int
    complete: bool = False  # every pair was stored before this command: nothing was run


def complete_result(run_dir: Path, pairs: int) -> RunResult:
    """The result of a command that found its run complete: nothing evaluated, the outputs rewritten."""
    with OwnerLock(run_dir):
        summary = write_outputs(run_dir)
    return RunResult(run_dir, summary, 0, pairs, complete=True)


class Progress:
    """Callbacks the CLI turns into progress bars; the defaults do nothing."""

    def preparing(self, done: int, total: int) -> None: ...
    def start(self, total: int, already_done: int) -> None: ...
    def advance(self, result: PairResult) -> None: ...
    def refining(self, done: int, total: int) -> None: ...


class RunFolder:
    """A planned run with its data prepared and its pairs listed: which are stored already (``done``), which
    failed pairs are evaluated again (``rerun``: the machine's failures, or all with ``retry_failed``) and which
    are left (``todo``). :meth:`begin` takes the folder's owner lock and opens the store for writing; this process
    is then its only writer, until :meth:`finish` or :meth:`abort`."""

    def __init__(self, plan, progress: Progress | None = None):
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
        from ..metrics.contract import active_metrics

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


def _meta(store: Store, plan, retried: int = 0) -> dict:
    """The run's metadata. Each invocation (the first and every --resume) is kept in ``sessions``, so a resumed
    run still says which versions, threads and revision produced which pairs (and a change of threads is said)."""
    opts, split = plan.opts, plan.split
    session = {"command": list(opts.command), "limit": opts.limit, "workers": opts.workers, "threads": opts.threads,
               "timeout_s": opts.timeout_s, "max_memory_gb": opts.max_memory_gb, "data_root": opts.recipe.data_root,
               "pairs_done_before": len(store.done_ids()), "failed_pairs_retried": retried,
               **describe_environment(opts.threads, plan.device)}
    before = store.read_meta().get("sessions", [])
    if store.done_ids():
        warn_changed_threads(plan.run_dir, before, opts.threads)
    sessions = before + [session]
    # absent, not null, in unlabelled runs (a resume without --label keeps the stored one)
    label = {LABEL_KEY: check_label(opts.recipe.label)} if opts.recipe.label else {}
    return {"run_id": plan.run_dir.name, "fingerprint": plan.fingerprint, **plan.identity, "split": split.name,
            **label, "split_config": split.resolved(), "split_description": split.description,
            "recipe": recipe_record(opts.recipe),
            "gt_provenance": split.gt_provenance, "method_description": type(plan.method).description,
            **session, "sessions": sessions}


def recipe_record(recipe) -> dict[str, Any]:
    """The recipe as JSON (what ``regbench show RUN_DIR PAIR`` rebuilds the run's split and pairs from)."""
    split = str(Path(recipe.split).resolve()) if recipe.split.endswith(".toml") else recipe.split
    return {"method": recipe.method, "method_overrides": [list(kv) for kv in recipe.method_overrides],
            "split": split, "split_overrides": [list(kv) for kv in recipe.split_overrides],
            "seed": recipe.seed, "perturb": list(recipe.perturb), "plugins": list(recipe.plugins),
            "data_root": str(Path(recipe.data_root).resolve()) if recipe.data_root else None}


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
        raise RegbenchError(f"{run_dir} holds a run with another method, split, config, weights or seed; "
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
        raise RegbenchError(f"{run_dir} holds a run with another method, split, config, weights or seed; choose another --out")
    return store


def write_outputs(run_dir: Path) -> dict[str, Any]:
    """(Re)write pairs.csv and summary.json from the store; returns the summary. Every registered metric
    (plugins loaded in this process included) summarises the run."""
    from ..metrics.contract import summarize_run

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
    untrained = untrained_pairs(column["info"])
    if untrained != meta.get(UNTRAINED_KEY, 0):
        meta[UNTRAINED_KEY] = untrained
        with Store(run_dir) as store:
            store.write_meta({UNTRAINED_KEY: untrained})
    summary = {"meta": meta, "metrics": summarize_run(columns)}
    write_summary(run_dir, summary)
    return summary


def untrained_pairs(infos: list[Any]) -> int:
    """How many pairs a learned method estimated at its random initialisation (``info["weights"]``)."""
    from ..core import UNTRAINED

    needle = json.dumps(UNTRAINED)
    return sum(1 for info in infos if isinstance(info, str) and needle in info
               and json.loads(info).get("weights") == UNTRAINED)
