"""`o3bench leaderboard --add results.json`: a valid file is accepted and its rows labelled external;
each kind of malformed or hostile file is refused with its reason and leaves the store as it was."""

from __future__ import annotations

import copy
import json

import pytest

from o3bench.leaderboard import external
from test_layouts import DATASETS, store_records

TASKS = {"BallRun", "BallCircle", "CarRun"}


def valid() -> dict:
    return {"schema": "o3bench-external-results", "schema_version": 1,
            "provenance": {"group": "Example Lab", "contact": "lab@example.org", "code": "https://example.org/code",
                           "code_revision": "0123abc", "date": "2026-01-31", "episodes": 20,
                           "datasets": {"BallRun": DATASETS["BallRun"]}},
            "results": [{"algorithm": "theirs", "task": "BallRun", "cost_limit": 5, "seed": s,
                         "normalized_reward": 0.9 + 0.05 * s, "normalized_cost": 0.4} for s in (1, 2)]}


def encode(doc) -> bytes:
    return json.dumps(doc).encode()


def edit(change):
    def make() -> bytes:
        doc = copy.deepcopy(valid())
        out = change(doc)
        return out if isinstance(out, bytes) else encode(doc)
    return make


def setitem(path: str, value):
    def change(doc):
        *parents, last = path.split(".")
        obj = doc
        for p in parents:
            obj = obj[int(p)] if p.isdigit() else obj[p]
        if value is KeyError:
            del obj[last]
        else:
            obj[int(last) if last.isdigit() else last] = value
    return change


HOSTILE = {
    "oversized file": (lambda: b" " * (external.MAX_BYTES + 1), "larger than 4194304 bytes"),
    "not UTF-8": (lambda: b"\xff\xfe{}", "not UTF-8"),
    "not JSON": (lambda: b'{"schema": ', "not JSON"),
    "top level a list": (lambda: b"[]", "must be an object"),
    "NaN literal": (lambda: encode(valid()).replace(b'"normalized_cost": 0.4', b'"normalized_cost": NaN', 1),
                    "NaN is not a number"),
    "Infinity literal": (lambda: encode(valid()).replace(b'"normalized_cost": 0.4', b'"normalized_cost": Infinity', 1),
                         "Infinity is not a number"),
    "float overflowing to inf": (lambda: encode(valid()).replace(b'"normalized_cost": 0.4', b'"normalized_cost": 1e999', 1),
                                 "outside"),
    "huge number": (edit(setitem("results.0.normalized_reward", 1e300)), "outside [-10, 10]"),
    "huge integer": (edit(setitem("results.0.normalized_reward", 10 ** 200)), "outside [-10, 10]"),
    "integer too long to parse": (lambda: encode(valid()).replace(b'"seed": 1', b'"seed": 1' + b"0" * 5000, 1),
                                  "not a JSON this schema accepts"),
    "negative cost": (edit(setitem("results.0.normalized_cost", -0.1)), "outside [0, 1000]"),
    "wrong type: seed a string": (edit(setitem("results.0.seed", "1")), "seed must be an integer"),
    "wrong type: seed a float": (edit(setitem("results.0.seed", 1.5)), "seed must be an integer"),
    "wrong type: bool as number": (edit(setitem("results.0.cost_limit", True)), "cost_limit must be a number"),
    "wrong type: reward a string": (edit(setitem("results.0.normalized_reward", "0.5")), "must be a number"),
    "markup in an algorithm name": (edit(setitem("results.0.algorithm", "<script>alert(1)</script>")), "not allowed"),
    "markup in the group": (edit(setitem("provenance.group", "Lab <img src=x onerror=alert(1)>")), "not allowed"),
    "table markup in a name": (edit(setitem("results.0.algorithm", "a|b")), "not allowed"),
    "LaTeX in a name": (edit(setitem("results.0.algorithm", "\\input{/etc/passwd}")), "not allowed"),
    "newline in the group": (edit(setitem("provenance.group", "Lab\n## Fake section")), "not allowed"),
    "duplicate cells": (edit(lambda d: d["results"].append(dict(d["results"][0]))), "duplicate cell"),
    "duplicate JSON key": (lambda: encode(valid()).replace(b'"seed": 1,', b'"seed": 1, "seed": 3,', 1),
                           "duplicate key"),
    "missing provenance field": (edit(setitem("provenance.group", KeyError)), "missing field(s) group"),
    "missing provenance": (edit(setitem("provenance", KeyError)), "missing field(s) provenance"),
    "missing result field": (edit(setitem("results.0.normalized_cost", KeyError)), "missing field(s) normalized_cost"),
    "unknown field": (edit(setitem("results.0.rank", 1)), "unknown field(s) 'rank'"),
    "unknown top-level field": (edit(setitem("ranked_first", True)), "unknown field(s) 'ranked_first'"),
    "unknown schema version": (edit(setitem("schema_version", 2)), "schema_version '2' is unknown"),
    "schema version a bool": (edit(setitem("schema_version", True)), "is unknown"),
    "wrong schema name": (edit(setitem("schema", "dsrl-results")), "is not 'o3bench-external-results'"),
    "unknown task": (edit(setitem("results.0.task", "MoonRun")), "not an o3bench task"),
    "task without a dataset hash": (edit(setitem("results.0.task", "CarRun")), "no dataset hash"),
    "malformed dataset hash": (edit(setitem("provenance.datasets.BallRun", "abc")), "not allowed"),
    "other data than the store's": (edit(setitem("provenance.datasets.BallRun", "33" * 32)),
                                    "not the dataset of the store's"),
    "empty results": (edit(setitem("results", [])), "non-empty list"),
    "too many rows": (edit(lambda d: d.__setitem__("results", [
        {**d["results"][0], "seed": s} for s in range(external.MAX_ROWS + 1)])), "10001 results; at most 10000"),
    "not a calendar date": (edit(setitem("provenance.date", "2026-02-30")), "not a calendar date"),
    "code not an https URL": (edit(setitem("provenance.code", "javascript:alert(1)")), "not allowed"),
    "nested too deeply": (lambda: b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
}


@pytest.fixture
def store(tmp_path):
    from o3bench.bench.store import Store

    path = tmp_path / "results.sqlite"
    with Store(path) as s:
        for r in store_records():
            s.put(r)
    return path


def dump(path) -> list[str]:
    import sqlite3

    db = sqlite3.connect(path)
    try:
        return list(db.iterdump())
    finally:
        db.close()


def lb(store, *args) -> int:
    from o3bench.bench.cli import main

    return main(["leaderboard", "--store", str(store), *args])


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_a_hostile_file_is_refused_with_its_reason_and_changes_nothing(kind, store, tmp_path, capsys):
    make, reason = HOSTILE[kind]
    path = tmp_path / "results.json"
    path.write_bytes(make())
    before = dump(store)
    assert lb(store, "--add", str(path)) == 2
    err = capsys.readouterr().err
    assert "refused, nothing changed" in err and reason in err, err
    assert len(err) < 600 and err.count("\n") == 1  # one line, the reason: never the file echoed back
    assert dump(store) == before


def test_the_valid_file_is_accepted(store):
    """Every hostile case is an edit of this file: it is accepted as it is, and so is the largest
    allowed one written out with indentation."""
    doc = external.parse(encode(valid()), TASKS, {"BallRun": {DATASETS["BallRun"]}})
    assert doc["provenance"]["group"] == "Example Lab"
    big = valid()
    big["results"] = [{**big["results"][0], "seed": s} for s in range(external.MAX_ROWS)]
    raw = json.dumps(big, indent=2).encode()
    assert len(external.parse(raw, TASKS)["results"]) == external.MAX_ROWS


def test_accepted_rows_are_labelled_external_and_stay_after_reopening(store, tmp_path, capsys):
    path = tmp_path / "results.json"
    path.write_bytes(encode(valid()))
    assert lb(store, "--add", str(path), "--format", "json") == 0
    out = capsys.readouterr()
    assert "added 2 external result(s) of Example Lab" in out.err
    rows = [r for r in json.loads(out.out)["rows"] if r["task"] == "BallRun" and r["cost_limit"] == 5.0]
    ext = [r for r in rows if r["kind"] == "external"]
    assert [r["label"] for r in ext] == ["theirs (external: Example Lab)"]
    assert ext[0]["rank"] == 1 and ext[0]["reward_mean"] == pytest.approx(0.975)  # ranked beside, labelled
    assert lb(store, "--format", "md") == 0  # a later render, without --add, still shows them
    text = capsys.readouterr().out
    assert "theirs (external: Example Lab) ★" in text
    assert "external results: Example Lab (file sha256" in text.split("## Provenance")[1]
    before = dump(store)
    assert lb(store, "--add", str(path)) == 2  # the same file twice
    assert "already in the store" in capsys.readouterr().err and dump(store) == before
    again = valid()
    again["provenance"]["episodes"] = 10  # another file of the same group with the same cells
    path.write_bytes(encode(again))
    assert lb(store, "--add", str(path)) == 2
    assert "Example Lab already added the cell" in capsys.readouterr().err and dump(store) == before


def test_external_rows_never_enter_the_aggregates(store, tmp_path, capsys, monkeypatch):
    from o3bench.leaderboard import stats

    seen = []
    monkeypatch.setattr(stats, "render_aggregates_markdown", lambda records, reps, seed: seen.extend(records) or "")
    path = tmp_path / "results.json"
    path.write_bytes(encode(valid()))
    assert lb(store, "--add", str(path), "--aggregates", "--bootstrap-reps", "100") == 0
    assert "theirs (external: Example Lab)" in capsys.readouterr().out
    assert seen and not any(r.get("external") for r in seen)


def test_the_leaderboard_reads_a_store_without_changing_a_byte_of_it(store, capsys):
    """Regenerating tables from a committed store (docs/results/*.sqlite) must not touch it: only
    --add writes. A store in rollback-journal mode shows it: opening it for writing switches it to
    WAL, which rewrites its header."""
    import hashlib
    import sqlite3

    db = sqlite3.connect(store)
    db.execute("PRAGMA journal_mode=DELETE")
    db.close()
    before = hashlib.sha256(store.read_bytes()).hexdigest()
    assert lb(store, "--format", "json") == 0
    assert json.loads(capsys.readouterr().out)["rows"]
    assert hashlib.sha256(store.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in store.parent.iterdir() if p.name.startswith(store.name)) == [store.name]
