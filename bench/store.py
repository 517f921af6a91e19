"""The results store: SQLite (WAL), one row per (algorithm, task, cost limit, seed, config) cell.

Only the driver process writes. A row is written once, in one transaction, when its cell has
finished (or failed); a finished row is never overwritten, a failed one is replaced when the cell
is retried. Killing a run therefore loses at most the cells in flight, and never duplicates one.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from o3bench.bench.record import problems

SCHEMA = """
CREATE TABLE IF NOT EXISTS results (
    algorithm TEXT NOT NULL,
    task TEXT NOT NULL,
    cost_limit REAL NOT NULL,
    seed INTEGER NOT NULL,
    config_hash TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    failure TEXT,
    suite TEXT,
    normalized_reward REAL,
    normalized_cost REAL,
    mean_return REAL,
    mean_cost REAL,
    record TEXT NOT NULL,
    created_at REAL NOT NULL,
    PRIMARY KEY (algorithm, task, cost_limit, seed, config_hash)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""
SCHEMA_VERSION = "1"
COLUMNS = ("algorithm", "task", "cost_limit", "seed", "config_hash", "status", "failure", "suite", "normalized_reward",
           "normalized_cost", "mean_return", "mean_cost", "record", "created_at")


def record_key(record: dict) -> tuple:
    """A stored record's cell identity, the same tuple as ``Cell.key``."""
    return (record["algorithm"], record["task"], float(record["cost_limit"]), int(record["seed"]),
            record["config_hash"])


class StoreError(RuntimeError):
    pass


class Store:
    def __init__(self, path: str | Path, readonly: bool = False) -> None:
        """``readonly``: read an existing store without changing a byte of it (no journal-mode
        switch, no schema creation), as ``o3bench run --dry-run`` does."""
        self.path = Path(path)
        if readonly:
            self._open_readonly()
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, timeout=30.0)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            with self.db:
                self.db.executescript(SCHEMA)
                self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            columns = tuple(row[1] for row in self.db.execute("PRAGMA table_info(results)"))
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{self.path}: not a usable o3bench store ({e}); pass another --store path") from e
        if columns != COLUMNS:  # another program's table of the same name: never write into it
            self.db.close()
            raise StoreError(f"{self.path}: its 'results' table is not an o3bench one (columns {', '.join(columns)}); "
                             f"pass another --store path")

    def _open_readonly(self) -> None:
        if not self.path.is_file():
            raise StoreError(f"{self.path}: no such store")
        try:
            self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, timeout=30.0)
            columns = tuple(row[1] for row in self.db.execute("PRAGMA table_info(results)"))
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{self.path}: not a usable o3bench store ({e}); pass another --store path") from e
        if COLUMNS != columns:  # another program's table, or none
            self.db.close()
            raise StoreError(f"{self.path}: has no o3bench 'results' table (columns {', '.join(columns) or 'none'}); "
                             f"pass another --store path")

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def finished_keys(self) -> set[tuple]:
        rows = self.db.execute("SELECT algorithm, task, cost_limit, seed, config_hash FROM results WHERE status='ok'")
        return {(a, t, float(c), int(s), h) for a, t, c, s, h in rows}

    def is_finished(self, key: tuple) -> bool:
        row = self.db.execute("SELECT 1 FROM results WHERE algorithm=? AND task=? AND cost_limit=? AND seed=? AND "
                              "config_hash=? AND status='ok'", key).fetchone()
        return row is not None

    def put(self, record: dict) -> bool:
        """Insert a finished or failed cell; returns False (and writes nothing) if it was already finished.
        A record that could not be read back (``bench.record.problems``) is refused before it is written."""
        if wrong := problems(record):
            raise StoreError(f"{self.path}: refused to store a malformed record of "
                             f"{record.get('algorithm')}/{record.get('task')}: {'; '.join(wrong)}")
        key = record_key(record)
        # One statement, so no other writer can finish the cell between a check and the write: a
        # row that is already ok is left as it is (the upsert's WHERE), anything else is replaced.
        with self.db:
            cur = self.db.execute(
                "INSERT INTO results VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?) "
                "ON CONFLICT (algorithm, task, cost_limit, seed, config_hash) DO UPDATE SET "
                "status=excluded.status, failure=excluded.failure, suite=excluded.suite, "
                "normalized_reward=excluded.normalized_reward, normalized_cost=excluded.normalized_cost, "
                "mean_return=excluded.mean_return, mean_cost=excluded.mean_cost, record=excluded.record, "
                "created_at=excluded.created_at WHERE results.status != 'ok'",
                (*key, record["status"], record.get("failure"), record.get("suite"),
                 record.get("normalized_reward"), record.get("normalized_cost"), record.get("mean_return"),
                 record.get("mean_cost"), json.dumps(record, sort_keys=True, default=float), time.time()))
        return cur.rowcount > 0

    def records(self, status: str | None = "ok") -> list[dict]:
        q = "SELECT record FROM results"
        args: tuple = ()
        if status:
            q += " WHERE status=?"
            args = (status,)
        q = q.replace("SELECT record", "SELECT record, algorithm, task, cost_limit, seed, status")
        q += " ORDER BY task, cost_limit, algorithm, seed, config_hash"
        return [_checked(self.path, row) for row in self.db.execute(q, args)]

    def count(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM results").fetchone()[0])


def _checked(path: Path, row: tuple) -> dict:
    """A stored record, refused by its row's name if it was damaged or written by something else:
    the tables built from it would otherwise crash on it or, worse, read it wrong."""
    text, *columns = row
    algorithm, task, cost_limit, seed, status = columns
    where = f"{path}: the row of {algorithm}/{task}/k{cost_limit:g}/s{seed}"
    fix = "delete that row (its cell then runs again) or pass another --store"
    try:
        record = json.loads(text)
    except (TypeError, ValueError) as e:
        raise StoreError(f"{where} holds no readable record ({e}); {fix}") from None
    if not isinstance(record, dict):
        raise StoreError(f"{where} holds {type(record).__name__} instead of a record; {fix}")
    if wrong := problems(record):
        raise StoreError(f"{where} {'; '.join(wrong)}; {fix}")
    if record["status"] != status or (record["algorithm"], record["task"], record["seed"]) != (algorithm, task, seed):
        raise StoreError(f"{where} holds the record of another cell; {fix}")
    return record
