"""The results store: one SQLite file per run folder, in WAL mode, one row per pair.

The store owns the row schema: a pair travels from the worker as a :class:`PairResult` holding whole 4x4
transforms, and only this module turns them into ``est_0..est_11`` / ``gt_0..gt_11`` columns (3x4 row-major)
and back (:func:`matrices`), and decides the column order of ``pairs.csv`` (:meth:`Store.write_csv`). Metric
columns come from the registered metrics (:mod:`regbench.metrics.contract`); a plugin metric's columns are added to the
table when a run first uses it.

Every finished pair is committed at once, so a run killed at any point (even ``kill -9``) keeps every pair it
finished; the primary key on ``pair_id`` makes a resumed run unable to duplicate one. Reports and exports are
queries over this file (:func:`read_run`).
"""

from __future__ import annotations

import contextlib
import csv
import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .. import se3
from ..errors import RegbenchError
from ..files import atomic_open, atomic_path
from ..metrics.contract import BASE_COLUMNS, LEADING_COLUMNS
from ..resources import describe as describe_resource

DB_NAME = "results.sqlite"
MATRIX_COLUMNS = tuple(f"est_{k}" for k in range(12)) + tuple(f"gt_{k}" for k in range(12))
# The built-in metrics' columns (the metrics' own list), after the transforms.
_REAL_COLUMNS = MATRIX_COLUMNS + BASE_COLUMNS
_KEY_COLUMNS = ("pair_id", "idx", "status", "error", "gt_provenance")
_TAIL_COLUMNS = ("info", "meta", "finished_at")
# failure: "method" or "machine" for a failed pair (failures.py); data_hash: what the pair was computed from
# (runfolder.pair_fingerprints). Both NULL in stores written before they existed.
_TEXT_COLUMNS = ("failure", "data_hash")
COLUMNS = _KEY_COLUMNS + _REAL_COLUMNS + _TAIL_COLUMNS + _TEXT_COLUMNS
# pairs.csv starts with these; the other columns follow in store order
CSV_FIRST = ("pair_id",) + MATRIX_COLUMNS + LEADING_COLUMNS + ("status",)


@dataclass
class PairResult:
    """One evaluated pair as the worker hands it over: whole 4x4 transforms (mapping the source into the
    target; ``T_est`` already composed with the initial guess ``T_init``) and the metrics' per-pair values."""

    pair_id: str
    idx: int
    T_gt: np.ndarray
    T_init: np.ndarray
    T_est: np.ndarray
    status: Literal["ok", "failed"] = "ok"
    error: str | None = None
    gt_provenance: str | None = None
    scores: dict[str, float | None] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    finished_at: float | None = None
    failure: str | None = None  # of a failed pair: "method" or "machine" (failures.py)
    data_hash: str | None = None  # what the pair was computed from (runfolder.pair_fingerprints)

    def values(self) -> dict[str, Any]:
        """The row as the store's columns (the one place a transform becomes 12 numbers)."""
        return {"pair_id": self.pair_id, "idx": self.idx, "status": self.status, "error": self.error,
                "gt_provenance": self.gt_provenance, "info": self.info, "meta": self.meta,
                "finished_at": self.finished_at, "failure": self.failure, "data_hash": self.data_hash,
                **_flat(self.T_est, "est"), **_flat(self.T_gt, "gt"), **self.scores}

    @classmethod
    def from_values(cls, row: dict[str, Any]) -> PairResult:
        """The inverse of :meth:`values`: a stored (or exported) row back as a result. ``T_init`` is not
        stored; it comes back as the identity."""
        scores = {k: v for k, v in row.items()
                  if k not in COLUMNS[:5] + _TAIL_COLUMNS + _TEXT_COLUMNS + MATRIX_COLUMNS}
        return cls(str(row["pair_id"]), int(row["idx"]), _matrix(row, "gt"), np.eye(4), _matrix(row, "est"),
                   row["status"], row.get("error"), row.get("gt_provenance"), scores, row.get("info"),
                   row.get("meta"), row.get("finished_at"), row.get("failure"), row.get("data_hash"))


def _matrix(row: dict[str, Any], prefix: str) -> np.ndarray:
    return se3.from_3x4_row([float(row[f"{prefix}_{k}"]) for k in range(12)])


def _flat(T: np.ndarray, prefix: str) -> dict[str, float]:
    return {f"{prefix}_{k}": v for k, v in enumerate(se3.to_3x4_row(T))}

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS run (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS pairs (
    pair_id TEXT PRIMARY KEY,
    idx INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    error TEXT,
    gt_provenance TEXT,
    {", ".join(f"{c} REAL" for c in _REAL_COLUMNS)},
    info TEXT,
    meta TEXT,
    finished_at REAL,
    {", ".join(f"{c} TEXT" for c in _TEXT_COLUMNS)}
);
"""


class Store:
    """A run's SQLite file. Open one per process; writes happen only in the run folder's owner (runfolder.py).

    ``read_only`` (reports, exports) never changes the file: a missing, empty or damaged store is an error, never
    an empty table, and columns an older store lacks read as NULL. A writable store is created complete (schema
    first, then moved into place), so an existing file without the tables is damage: refused, not restarted.
    """

    def __init__(self, run_dir: Path | str, metric_columns: tuple[str, ...] = (), read_only: bool = False):
        """``metric_columns``: REAL columns of plugin metrics this run stores (added when missing)."""
        self.path = Path(run_dir) / DB_NAME
        self.read_only = read_only
        self.db: sqlite3.Connection | None = None
        try:
            self._connect(metric_columns)
        except sqlite3.DatabaseError as exc:
            self._close_quietly()
            if (resource := describe_resource(exc)) is not None:  # a full disk, a file-size limit: not damage
                raise RegbenchError(f"{self.path}: {resource}") from None
            raise RegbenchError(f"results store {self.path} is unreadable ({exc}): it may be damaged; keep a copy, "
                                f"and rerun into another --out") from None
        except OSError as exc:
            self._close_quietly()
            raise RegbenchError(f"cannot open results store {self.path}: {exc.strerror or exc}") from None
        except BaseException:
            self._close_quietly()
            raise

    def _connect(self, metric_columns: tuple[str, ...]) -> None:
        if self.read_only:
            if not self.path.is_file():
                raise RegbenchError(f"{self.path.parent} has no results store ({DB_NAME})")
            self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=30,
                                      isolation_level=None)
        else:
            if not self.path.exists():
                self._create()
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            self.db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable against process death
        self._check_tables()
        self._add_missing_columns(metric_columns)

    def _close_quietly(self) -> None:
        if self.db is not None:
            self.db.close()

    def _create(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.path) as tmp:
            db = sqlite3.connect(tmp)
            try:
                db.execute("PRAGMA journal_mode=WAL")
                db.executescript(_SCHEMA)
            finally:
                db.close()

    def _check_tables(self) -> None:
        tables = {row[0] for row in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not {"run", "pairs"} <= tables:
            size = self.path.stat().st_size
            what = "is empty (0 bytes)" if size == 0 else f"has no regbench tables ({size} bytes)"
            raise RegbenchError(f"results store {self.path} {what}: it is not a regbench run, or it was damaged; "
                                f"keep it as it is, and rerun into another --out")
        if self.read_only:
            problems = [row[0] for row in self.db.execute("PRAGMA quick_check")]
            if problems != ["ok"]:
                raise RegbenchError(f"results store {self.path} is damaged ({problems[0]}); keep a copy, and rerun "
                                    f"into another --out")

    def _add_missing_columns(self, metric_columns: tuple[str, ...]) -> None:
        """A store written by an older regbench lacks columns added since, and a plugin metric brings its own;
        they are nullable, so add them (read-only: they read as NULL). ``self.columns``: every column, plugin
        ones before the tail."""
        have = [row[1] for row in self.db.execute("PRAGMA table_info(pairs)")]
        if not self.read_only:
            with self._writing():
                for column in dict.fromkeys(_REAL_COLUMNS + tuple(metric_columns) + _TEXT_COLUMNS):
                    if column not in have:
                        _check_identifier(column)
                        kind = "TEXT" if column in _TEXT_COLUMNS else "REAL"
                        self.db.execute(f'ALTER TABLE pairs ADD COLUMN "{column}" {kind}')
                        have.append(column)
        self._have = set(have)
        extra = tuple(c for c in have if c not in COLUMNS)
        self.real_columns = _REAL_COLUMNS + extra
        self.columns = _KEY_COLUMNS + self.real_columns + _TAIL_COLUMNS + _TEXT_COLUMNS

    def _select(self, columns: tuple[str, ...]) -> str:
        """A select list of ``columns``; those an older store lacks (opened read-only, so not added) are NULL."""
        return ", ".join(f'"{c}"' if c in self._have else f'NULL AS "{c}"' for c in columns)

    @contextlib.contextmanager
    def _writing(self):
        """One explicit transaction. The connection is in autocommit mode: Python's sqlite3 would otherwise open
        transactions (and count changed rows) from the statement's text as the process locale case-folds it,
        and under tr_TR an INSERT is not a statement that changes rows."""
        try:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield
            except BaseException:
                if self.db.in_transaction:
                    self.db.execute("ROLLBACK")
                raise
            self.db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            if (resource := describe_resource(exc)) is not None:  # nothing committed is lost: --resume continues
                raise RegbenchError(f"{self.path}: {resource}") from None
            raise

    @contextlib.contextmanager
    def _reading(self):
        try:
            yield
        except sqlite3.DatabaseError as exc:
            raise RegbenchError(f"results store {self.path} is damaged ({exc}); keep a copy, and rerun into "
                                f"another --out") from None

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write_meta(self, meta: dict[str, Any]) -> None:
        with self._writing():
            self.db.executemany("INSERT OR REPLACE INTO run VALUES (?, ?)",
                                [(k, json.dumps(v, default=str)) for k, v in meta.items()])

    def delete_meta(self, key: str) -> None:
        with self._writing():
            self.db.execute("DELETE FROM run WHERE key = ?", (key,))

    def read_meta(self) -> dict[str, Any]:
        with self._reading():
            items = self.db.execute("SELECT key, value FROM run").fetchall()
        try:
            return {k: json.loads(v) for k, v in items}
        except (TypeError, ValueError) as exc:
            raise RegbenchError(f"results store {self.path} holds run metadata that is not JSON ({exc}): it was "
                                f"damaged or written by another program; rerun into another --out") from None

    def done_ids(self) -> set[str]:
        with self._reading():
            return {row[0] for row in self.db.execute("SELECT pair_id FROM pairs")}

    def outcomes(self) -> list[tuple[str, str, str | None, str | None, str | None]]:
        """(pair_id, status, failure, error, data_hash) of every stored pair: what a resume decides from."""
        with self._reading():
            columns = ("pair_id", "status", "failure", "error", "data_hash")
            return self.db.execute(f"SELECT {self._select(columns)} FROM pairs").fetchall()

    def add(self, result: PairResult) -> None:
        """Commit one finished pair (metric columns it has no value for are NULL). A pair already stored as
        failed is replaced (a retry); one stored as ok never is."""
        row = result.values()
        values = []
        for column in self.columns:
            value = row.get(column)
            if column in ("info", "meta") and value is not None:
                value = json.dumps(value, default=_json_default)
            elif column in self.real_columns and value is not None:
                value = float(value)
            values.append(value)
        names = ", ".join(f'"{c}"' for c in self.columns)
        updates = ", ".join(f'"{c}" = excluded."{c}"' for c in self.columns if c != "pair_id")
        with self._writing():
            self.db.execute(f"INSERT INTO pairs ({names}) VALUES ({', '.join('?' * len(self.columns))}) "
                            f"ON CONFLICT (pair_id) DO UPDATE SET {updates} WHERE pairs.status = 'failed'", values)
            # SQLite's own count, never cursor.rowcount (see _writing)
            changed = self.db.execute("SELECT changes()").fetchone()[0]
        if changed != 1:
            raise RegbenchError(f"pair {result.pair_id} is already stored in {self.path} as finished")

    def set_scores(self, pair_id: str, scores: dict[str, float | None]) -> None:
        """Set metric columns of one stored pair (a rescore; the columns exist: ``metric_columns``)."""
        for column in scores:
            if column not in self.real_columns:
                raise RegbenchError(f"{self.path} has no metric column {column!r}")
        assignments = ", ".join(f'"{c}" = ?' for c in scores)
        values = [None if v is None else float(v) for v in scores.values()]
        with self.db:
            self.db.execute(f"UPDATE pairs SET {assignments} WHERE pair_id = ?", [*values, pair_id])

    def rows(self) -> list[tuple]:
        """All pairs as tuples in ``self.columns`` order, in pair order (no pandas: the run path stays light)."""
        with self._reading():
            return self.db.execute(f"SELECT {self._select(self.columns)} FROM pairs ORDER BY idx").fetchall()

    def frame(self):
        """All pairs as a pandas DataFrame, in pair order."""
        import pandas as pd

        return pd.DataFrame(self.rows(), columns=list(self.columns))

    def write_csv(self, path: Path) -> list[tuple]:
        """Write ``pairs.csv`` (atomically) in its column order; returns the rows in store order."""
        rows = self.rows()
        order = list(CSV_FIRST) + [c for c in self.columns if c not in CSV_FIRST]
        position = [self.columns.index(c) for c in order]
        with atomic_open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(order)
            writer.writerows([row[k] for k in position] for row in rows)
        return rows

    def run_columns(self, rows: list[tuple] | None = None):
        """The stored pairs column by column, for the metrics' summaries (:class:`regbench.metrics.contract.RunColumns`)."""
        from ..metrics.contract import RunColumns

        rows = self.rows() if rows is None else rows
        column = {name: [row[k] for row in rows] for k, name in enumerate(self.columns)}
        return RunColumns([str(p) for p in column["pair_id"]],
                          np.array([status == "ok" for status in column["status"]], dtype=bool),
                          {name: np.array(column[name], dtype=float) for name in self.real_columns}), column


def _check_identifier(name: str) -> None:
    if not name.isidentifier():
        raise RegbenchError(f"metric column {name!r} is not a valid column name (letters, digits, underscores)")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def frame_columns(df):
    """A pairs DataFrame column by column, for the metrics (:class:`regbench.metrics.contract.RunColumns`)."""
    import pandas as pd

    from ..metrics.contract import RunColumns

    skip = set(_KEY_COLUMNS + _TAIL_COLUMNS + _TEXT_COLUMNS)
    values = {name: pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
              for name in df.columns if name not in skip}
    return RunColumns([str(p) for p in df["pair_id"]], (df["status"] == "ok").to_numpy(), values)


def matrices(df, prefix: str) -> np.ndarray:
    """(N, 4, 4) transforms from the ``est_*`` or ``gt_*`` columns of a pairs frame (NaN rows stay NaN)."""
    values = df[[f"{prefix}_{k}" for k in range(12)]].to_numpy(dtype=np.float64).reshape(-1, 3, 4)
    out = np.zeros((len(values), 4, 4))
    out[:, :3, :4] = values
    out[:, 3, 3] = 1.0
    return out


def pairs_provenance(values: Any, default: str) -> str:
    """The ground-truth provenance the stored pairs say (a perturbation such as se3 can replace the split's), or
    ``default`` when they say nothing."""
    kinds = sorted({v for v in values if isinstance(v, str) and v})
    if not kinds:
        return default
    return kinds[0] if len(kinds) == 1 else "mixed: " + "; ".join(kinds)


def read_run(run_dir: Path | str) -> tuple[dict[str, Any], Any]:
    """(run metadata, pairs DataFrame) of a run folder; a folder without a store is a clear error."""
    run_dir = Path(run_dir)
    if not (run_dir / DB_NAME).is_file():
        raise RegbenchError(f"{run_dir} is not a regbench run folder (no {DB_NAME}); make one with `regbench run`")
    with Store(run_dir, read_only=True) as store:
        meta = store.read_meta()
        if not all(key in meta for key in ("run_id", "method", "split")):
            raise RegbenchError(f"{run_dir} holds no run yet: its `regbench run` stopped before it listed the pairs; "
                                f"run it again")
        return meta, store.frame()
