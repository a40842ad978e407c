"""The results store: stores written by an older regbench stay readable."""

from __future__ import annotations

import sqlite3

from regbench.runs.store import COLUMNS, DB_NAME, Store


def test_an_older_store_gains_the_new_columns(tmp_path):
    old = [c for c in COLUMNS if c != "indoor_err_m2"]
    with sqlite3.connect(tmp_path / DB_NAME) as db:
        db.execute("CREATE TABLE run (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        db.execute(f"CREATE TABLE pairs ({', '.join(old)})")
        db.execute("INSERT INTO pairs (pair_id, idx, status) VALUES ('00/000000-000001', 0, 'ok')")
    with Store(tmp_path) as store:
        df = store.frame()
    assert list(df.columns) == list(COLUMNS)
    assert df["indoor_err_m2"].isna().all() and df["pair_id"].iloc[0] == "00/000000-000001"
