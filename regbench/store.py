"""The results store: one SQLite file per run folder, in WAL mode, one row per pair.

Every finished pair is committed at once, so a run killed at any point (even ``kill -9``) keeps every pair it
finished; the primary key on ``pair_id`` makes a resumed run unable to duplicate one. Reports and exports are
queries over this file (:func:`read_run`).
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from .errors import RegbenchError
from .metrics import PAIR_COLUMNS

DB_NAME = "results.sqlite"
MATRIX_COLUMNS = tuple(f"est_{k}" for k in range(12)) + tuple(f"gt_{k}" for k in range(12))
# indoor_err_m2: the 3DMatch covariance error (metrics_indoor), NULL for pairs without a gt.info covariance
_REAL_COLUMNS = MATRIX_COLUMNS + PAIR_COLUMNS + ("time_s", "mem_mb", "indoor_err_m2")
# failure: "method" or "machine" for failed pairs (failures.py); data_hash: what the pair was computed from
# (runfolder.pair_fingerprints). Both NULL in stores written before they existed.
_TEXT_COLUMNS = ("failure", "data_hash")
COLUMNS = ("pair_id", "idx", "status", "error", "gt_provenance") + _REAL_COLUMNS + ("info", "meta", "finished_at") + \
    _TEXT_COLUMNS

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
    an empty table. A writable store is created complete (schema first, then moved into place), so an existing
    file without the tables is damage, and is refused rather than silently restarted.
    """

    def __init__(self, run_dir: Path | str, read_only: bool = False):
        self.path = Path(run_dir) / DB_NAME
        self.read_only = read_only
        self.db: sqlite3.Connection | None = None
        try:
            self._connect()
        except sqlite3.DatabaseError as exc:
            self._close_quietly()
            raise RegbenchError(f"results store {self.path} is unreadable ({exc}): it may be damaged; keep a copy, "
                                f"and rerun into another --out") from None
        except OSError as exc:
            self._close_quietly()
            raise RegbenchError(f"cannot open results store {self.path}: {exc.strerror or exc}") from None
        except BaseException:
            self._close_quietly()
            raise

    def _connect(self) -> None:
        if self.read_only:
            if not self.path.is_file():
                raise RegbenchError(f"{self.path.parent} has no results store ({DB_NAME})")
            self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        else:
            if not self.path.exists():
                self._create()
            self.db = sqlite3.connect(self.path, timeout=30)
            self.db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: durable against process death
        self._check_tables()
        if not self.read_only:
            self._add_missing_columns()

    def _close_quietly(self) -> None:
        if self.db is not None:
            self.db.close()

    def _create(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f"{DB_NAME}.tmp{os.getpid()}")
        tmp.unlink(missing_ok=True)
        db = sqlite3.connect(tmp)
        try:
            db.execute("PRAGMA journal_mode=WAL")
            db.executescript(_SCHEMA)
        finally:
            db.close()
        os.replace(tmp, self.path)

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

    def _add_missing_columns(self) -> None:
        """A store written by an older regbench lacks columns added since; they are nullable, so add them."""
        have = {row[1] for row in self.db.execute("PRAGMA table_info(pairs)")}
        with self.db:
            for column in _REAL_COLUMNS + _TEXT_COLUMNS:
                if column not in have:
                    kind = "TEXT" if column in _TEXT_COLUMNS else "REAL"
                    self.db.execute(f"ALTER TABLE pairs ADD COLUMN {column} {kind}")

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
        with self.db:
            self.db.executemany("INSERT OR REPLACE INTO run VALUES (?, ?)",
                                [(k, json.dumps(v, default=str)) for k, v in meta.items()])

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

    def _select(self, columns: tuple[str, ...]) -> str:
        """A select list of ``columns``; those an older store lacks (opened read-only, so not added) are NULL."""
        with self._reading():
            have = {row[1] for row in self.db.execute("PRAGMA table_info(pairs)")}
        return ", ".join(c if c in have else f"NULL AS {c}" for c in columns)

    def add(self, row: dict[str, Any]) -> None:
        """Commit one finished pair (a dict with the keys of :data:`COLUMNS`; missing reals are NULL). A pair
        already stored as failed is replaced (a retry); one stored as ok never is."""
        values = []
        for column in COLUMNS:
            value = row.get(column)
            if column in ("info", "meta") and value is not None:
                value = json.dumps(value, default=_json_default)
            elif column in _REAL_COLUMNS and value is not None:
                value = float(value)
            values.append(value)
        updates = ", ".join(f"{c} = excluded.{c}" for c in COLUMNS if c != "pair_id")
        with self.db:
            changed = self.db.execute(f"INSERT INTO pairs ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))}) "
                                      f"ON CONFLICT (pair_id) DO UPDATE SET {updates} WHERE pairs.status = 'failed'",
                                      values).rowcount
        if changed != 1:
            raise RegbenchError(f"pair {row.get('pair_id')} is already stored in {self.path} as finished")

    def rows(self) -> list[tuple]:
        """All pairs as tuples in :data:`COLUMNS` order, in pair order (no pandas: the run path stays light)."""
        with self._reading():
            return self.db.execute(f"SELECT {self._select(COLUMNS)} FROM pairs ORDER BY idx").fetchall()

    def frame(self):
        """All pairs as a pandas DataFrame, in pair order."""
        import pandas as pd

        return pd.DataFrame(self.rows(), columns=list(COLUMNS))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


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
