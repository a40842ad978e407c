"""Rescoring: a metric's columns computed for the pairs a run already stored, from their stored transforms, without
running the method again.

Each pair is scored as the runner would score it (:class:`~regbench.metrics.contract.ScoredPair` with the stored
``T_est``, ``T_gt``, status, time and memory), except that the store keeps neither the initial guess (``T_init`` is
the identity) nor the pair's scans and split entry (``spec`` and ``dataset`` are None): a metric that needs them
(``needs_data``) is refused. Pairs whose columns already hold a value are kept, so an interrupted rescore goes on
where it stopped; every pair is committed as it is scored. The run's metadata records each rescore (``rescored``),
and ``pairs.csv`` and ``summary.json`` are rewritten.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import RegbenchError
from .folder import OwnerLock, write_outputs
from .store import DB_NAME, PairResult, Store

RESCORED_KEY = "rescored"


@dataclass
class Rescored:
    run_dir: Path
    metric: str
    scored: int  # pairs scored now
    kept: int  # pairs that already had a value


def check_rescorable(metric) -> None:
    """A metric that needs what only a run has is refused, in one line that says why."""
    if getattr(metric, "needs_data", False):
        raise RegbenchError(f"metric {metric.name!r} needs what only a run has (the pair's scans or split entry, or "
                            f"the method's own measurements), not just the stored transforms: rerun the method "
                            f"(regbench run --resume into a new --out) to compute it")
    if not metric.columns:
        raise RegbenchError(f"metric {metric.name!r} stores no per-pair column: there is nothing to rescore")


def rescore_run(run_dir: Path | str, metric, source: str, progress=None) -> Rescored:
    """Score ``metric`` for every pair of ``run_dir`` that has no value for it yet. ``source``: where the metric
    comes from (a plugin file, or "built-in"), recorded in the run's metadata; ``progress(done, total)``."""
    from ..metrics.contract import ScoredPair

    check_rescorable(metric)
    run_dir = Path(run_dir)
    if not (run_dir / DB_NAME).is_file():
        raise RegbenchError(f"{run_dir} is not a regbench run folder (no {DB_NAME})"
                            + ("" if run_dir.exists() else ": it does not exist"))
    with OwnerLock(run_dir):  # no run writes the folder meanwhile (a busy folder is refused, naming its owner)
        with Store(run_dir, metric_columns=tuple(metric.columns)) as store:
            meta = store.read_meta()
            if "run_id" not in meta:
                raise RegbenchError(f"{run_dir} holds no run yet: its `regbench run` stopped before it listed the pairs")
            rows = [dict(zip(store.columns, row)) for row in store.rows()]
            todo = [r for r in rows if all(_missing(r.get(c)) for c in metric.columns)]
            for done, row in enumerate(todo, start=1):
                result = PairResult.from_values(row)
                pair = ScoredPair(result.pair_id, result.T_est, result.T_gt, result.T_init, result.status == "ok",
                                  _number(row.get("time_s")), _number(row.get("mem_mb")))
                values = metric.score(pair)
                store.set_scores(result.pair_id, {c: values.get(c) for c in metric.columns})
                if progress is not None:
                    progress(done, len(todo))
            history = list(meta.get(RESCORED_KEY) or [])
            history.append(_record(metric, source, len(todo), len(rows) - len(todo)))
            store.write_meta({RESCORED_KEY: history})
        write_outputs(run_dir)
    return Rescored(run_dir, metric.name, len(todo), len(rows) - len(todo))


def _record(metric, source: str, scored: int, kept: int) -> dict[str, Any]:
    from importlib.metadata import version

    return {"metric": metric.name, "columns": list(metric.columns), "source": source, "scored": scored,
            "kept": kept, "at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "regbench": version("regbench")}


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _number(value: Any) -> float:
    return float("nan") if value is None else float(value)
