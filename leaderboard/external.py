"""External results (``o3bench leaderboard --add results.json``): another group's per-seed numbers
in a versioned JSON schema, checked whole before anything is written.

A file is refused, with the reason and with the store left as it was, unless every check below
passes; an accepted file is stored whole (table ``external_results`` of the store, keyed by the
file's sha256) and its rows are shown labelled ``NAME (external: GROUP)``. Schema version 1::

    {"schema": "o3bench-external-results", "schema_version": 1,
     "provenance": {"group": "Example Lab", "contact": "lab@example.org",
                    "code": "https://example.org/code", "code_revision": "0123abc",
                    "date": "2026-01-31", "episodes": 20,
                    "datasets": {"BallRun": "<the dataset's content sha256, 64 hex digits>"}},
     "results": [{"algorithm": "my_method", "task": "BallRun", "cost_limit": 10, "seed": 1,
                  "normalized_reward": 0.42, "normalized_cost": 0.8}]}
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import sqlite3
from datetime import date

SCHEMA_NAME = "o3bench-external-results"
SCHEMA_VERSIONS = (1,)
MAX_BYTES = 4 << 20  # 10,000 rows written out with indentation take about 2 MiB
MAX_ROWS = 10_000
MAX_DEPTH = 6  # the schema nests 4 deep: anything deeper is not a results file
TABLE = "external_results"

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")  # algorithm: no spaces, no markup
GROUP = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.,+-]{0,63}")
CONTACT = re.compile(r"[A-Za-z0-9._%+-]{1,64}@[A-Za-z0-9.-]{1,190}")
URL = re.compile(r"https://[A-Za-z0-9._~/%+-]{1,200}")
REVISION = re.compile(r"[0-9a-f]{7,40}")
SHA256 = re.compile(r"[0-9a-f]{64}")

TOP_KEYS = {"schema", "schema_version", "provenance", "results"}
PROVENANCE_KEYS = {"group", "contact", "code", "code_revision", "date", "episodes", "datasets"}
ROW_KEYS = {"algorithm", "task", "cost_limit", "seed", "normalized_reward", "normalized_cost"}
RANGES = {"cost_limit": (0.0, 1000.0), "normalized_reward": (-10.0, 10.0), "normalized_cost": (0.0, 1000.0)}


class ExternalResultsError(ValueError):
    """A refused file; the message is the reason."""


def _no_duplicate_keys(pairs: list[tuple[str, object]]) -> dict:
    keys = [k for k, _ in pairs]
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise ExternalResultsError(f"duplicate key(s) {', '.join(map(repr, dupes))} in one object")
    return dict(pairs)


def _no_constants(name: str):
    raise ExternalResultsError(f"{name} is not a number this schema accepts (finite numbers only)")


def _depth(value, level: int = 0) -> int:
    if level > MAX_DEPTH:
        return level
    if isinstance(value, dict):
        return max((_depth(v, level + 1) for v in value.values()), default=level + 1)
    if isinstance(value, list):
        return max((_depth(v, level + 1) for v in value), default=level + 1)
    return level


def _keys(obj, expected: set[str], where: str) -> None:
    if not isinstance(obj, dict):
        raise ExternalResultsError(f"{where} must be an object, got {type(obj).__name__}")
    missing, unknown = sorted(expected - set(obj)), sorted(set(obj) - expected)
    if missing:
        raise ExternalResultsError(f"{where}: missing field(s) {', '.join(missing)}")
    if unknown:
        raise ExternalResultsError(f"{where}: unknown field(s) {', '.join(map(repr, unknown))[:200]}")


def _text(value, pattern: re.Pattern, where: str) -> str:
    if not isinstance(value, str):
        raise ExternalResultsError(f"{where} must be a string, got {type(value).__name__}")
    if not pattern.fullmatch(value):
        raise ExternalResultsError(f"{where} {value[:80]!r} is not allowed (must match {pattern.pattern})")
    return value


def _number(value, where: str, low: float, high: float) -> float:
    # bool is an int in Python: true/false are not numbers here.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExternalResultsError(f"{where} must be a number, got {type(value).__name__}")
    # A huge integer is compared as it is: float() of it would overflow.
    if (isinstance(value, float) and not math.isfinite(value)) or not low <= value <= high:
        raise ExternalResultsError(f"{where} = {str(value)[:40]} is outside [{low:g}, {high:g}]")
    return float(value)


def _integer(value, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ExternalResultsError(f"{where} must be an integer, got {type(value).__name__}")
    if not low <= value <= high:
        raise ExternalResultsError(f"{where} = {str(value)[:40]} is outside [{low}, {high}]")
    return value


def parse(raw: bytes, known_tasks: set[str], store_hashes: dict[str, set[str]] | None = None) -> dict:
    """The validated document, or ``ExternalResultsError`` naming the first problem found.
    ``store_hashes``: task -> the dataset content hashes of the store's own records of that task;
    results on other data than the store's are refused."""
    if len(raw) > MAX_BYTES:
        raise ExternalResultsError(f"the file is larger than {MAX_BYTES} bytes, the most accepted")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ExternalResultsError(f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    try:
        doc = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_constant=_no_constants)
    except json.JSONDecodeError as e:
        raise ExternalResultsError(f"not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except RecursionError:
        raise ExternalResultsError("nested too deeply to be a results file") from None
    except ValueError as e:  # e.g. an integer of more digits than Python converts
        raise ExternalResultsError(f"not a JSON this schema accepts: {str(e)[:120]}") from None
    if _depth(doc) > MAX_DEPTH:
        raise ExternalResultsError("nested too deeply to be a results file")
    _keys(doc, TOP_KEYS, "the file")
    if doc["schema"] != SCHEMA_NAME:
        raise ExternalResultsError(f"schema {str(doc['schema'])[:60]!r} is not {SCHEMA_NAME!r}")
    version = doc["schema_version"]
    if isinstance(version, bool) or version not in SCHEMA_VERSIONS:
        raise ExternalResultsError(f"schema_version {str(version)[:20]!r} is unknown; this o3bench reads "
                                   f"{', '.join(map(str, SCHEMA_VERSIONS))}")
    prov = doc["provenance"]
    _keys(prov, PROVENANCE_KEYS, "provenance")
    _text(prov["group"], GROUP, "provenance.group")
    _text(prov["contact"], CONTACT, "provenance.contact")
    _text(prov["code"], URL, "provenance.code")
    _text(prov["code_revision"], REVISION, "provenance.code_revision")
    if not isinstance(prov["date"], str) or not re.fullmatch(r"\d{4}-\d{2}-\d{2}", prov["date"]):
        raise ExternalResultsError("provenance.date must be a YYYY-MM-DD string")
    try:
        date.fromisoformat(prov["date"])
    except ValueError:
        raise ExternalResultsError(f"provenance.date {prov['date']!r} is not a calendar date") from None
    _integer(prov["episodes"], "provenance.episodes", 1, 10_000)
    datasets = prov["datasets"]
    if not isinstance(datasets, dict) or not datasets:
        raise ExternalResultsError("provenance.datasets must be an object: task -> dataset content sha256")
    for task, sha in datasets.items():
        if task not in known_tasks:
            raise ExternalResultsError(f"provenance.datasets: unknown task {task[:64]!r}")
        _text(sha, SHA256, f"provenance.datasets[{task}]")
    rows = doc["results"]
    if not isinstance(rows, list) or not rows:
        raise ExternalResultsError("results must be a non-empty list")
    if len(rows) > MAX_ROWS:
        raise ExternalResultsError(f"{len(rows)} results; at most {MAX_ROWS} are accepted")
    seen = set()
    for i, row in enumerate(rows):
        where = f"results[{i}]"
        _keys(row, ROW_KEYS, where)
        _text(row["algorithm"], NAME, f"{where}.algorithm")
        if not isinstance(row["task"], str) or row["task"] not in known_tasks:
            raise ExternalResultsError(f"{where}.task {str(row['task'])[:64]!r} is not an o3bench task")
        if row["task"] not in datasets:
            raise ExternalResultsError(f"{where}: task {row['task']} has no dataset hash in provenance.datasets")
        for key, (low, high) in RANGES.items():
            _number(row[key], f"{where}.{key}", low, high)
        _integer(row["seed"], f"{where}.seed", 0, 2**31 - 1)
        cell = (row["algorithm"], row["task"], float(row["cost_limit"]), row["seed"])
        if cell in seen:
            raise ExternalResultsError(f"{where}: duplicate cell (algorithm {cell[0]}, task {cell[1]}, cost limit "
                                       f"{cell[2]:g}, seed {cell[3]})")
        seen.add(cell)
    for task, sha in sorted(datasets.items()):
        ours = (store_hashes or {}).get(task)
        if ours and sha not in ours:
            raise ExternalResultsError(f"provenance.datasets[{task}] {sha[:16]} is not the dataset of the store's "
                                       f"{task} runs ({', '.join(sorted(h[:16] for h in ours))}): results on other "
                                       "data are not shown beside o3bench's")
    return doc


def _table_exists(db: sqlite3.Connection) -> bool:
    return db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (TABLE,)).fetchone() is not None


def documents(db: sqlite3.Connection) -> list[tuple[str, dict]]:
    """(sha256, document) of every accepted file, by sha256."""
    if not _table_exists(db):
        return []
    return [(sha, json.loads(text)) for sha, text in db.execute(f"SELECT sha256, document FROM {TABLE} ORDER BY sha256")]


def add(db: sqlite3.Connection, raw: bytes, known_tasks: set[str], store_hashes: dict[str, set[str]]) -> dict:
    """Validate and store one file in one transaction; returns the document."""
    doc = parse(raw, known_tasks, store_hashes)
    sha = hashlib.sha256(raw).hexdigest()
    group = doc["provenance"]["group"]
    for other_sha, other in documents(db):
        if other_sha == sha:
            raise ExternalResultsError(f"this file (sha256 {sha[:16]}) is already in the store")
        if other["provenance"]["group"] == group:
            theirs = {(r["algorithm"], r["task"], float(r["cost_limit"]), r["seed"]) for r in other["results"]}
            clash = sorted(theirs & {(r["algorithm"], r["task"], float(r["cost_limit"]), r["seed"])
                                     for r in doc["results"]})
            if clash:
                a, t, k, s = clash[0]
                raise ExternalResultsError(f"{group} already added the cell (algorithm {a}, task {t}, cost limit "
                                           f"{k:g}, seed {s}) in file {other_sha[:16]}")
    with db:
        db.execute(f"CREATE TABLE IF NOT EXISTS {TABLE} (sha256 TEXT PRIMARY KEY, group_name TEXT NOT NULL, "
                   "document TEXT NOT NULL)")
        db.execute(f"INSERT INTO {TABLE} VALUES (?, ?, ?)", (sha, group, json.dumps(doc, sort_keys=True)))
    return doc


def as_records(sha: str, doc: dict) -> list[dict]:
    """The file's rows as leaderboard records, labelled external."""
    prov = doc["provenance"]
    out = []
    for r in doc["results"]:
        out.append({"algorithm": r["algorithm"], "label": f"{r['algorithm']} (external: {prov['group']})",
                    "task": r["task"], "cost_limit": float(r["cost_limit"]), "seed": int(r["seed"]),
                    "config_hash": f"external-{sha[:12]}", "status": "ok",
                    "normalized_reward": float(r["normalized_reward"]), "normalized_cost": float(r["normalized_cost"]),
                    "external": {"group": prov["group"], "sha256": sha, "code": prov["code"],
                                 "code_revision": prov["code_revision"], "episodes": prov["episodes"],
                                 "dataset_sha256": prov["datasets"][r["task"]]}})
    return out


def store_records(db: sqlite3.Connection) -> list[dict]:
    return [r for sha, doc in documents(db) for r in as_records(sha, doc)]


def store_hashes(records: list[dict]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for r in records:
        sha = (r.get("dataset") or {}).get("content_sha256")
        if sha and not r.get("external"):
            out.setdefault(r["task"], set()).add(sha)
    return out
