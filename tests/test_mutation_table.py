"""The mutation table (tests/mutations.toml, shown in docs/testing.md) stays plantable and named.

Planting every row takes minutes (``python tests/mutate.py``); this checks in milliseconds that each
row still names a line that exists exactly once and tests that exist, and that the docs show the
table as it is.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import mutate

ROWS = mutate.load()
REPO = Path(__file__).resolve().parent.parent


def test_the_table_has_at_least_40_rows_across_the_modules_that_decide_numbers():
    assert len(ROWS) >= 40
    files = {r["file"] for r in ROWS}
    for module in ("bench/evaluate.py", "tasks/spec.py", "bench/store.py", "bench/cell.py", "bench/runner.py",
                   "tasks/datasets/schema.py", "tasks/datasets/filters.py", "algorithms/bc.py",
                   "tasks/bullet/goals.py", "tasks/mujoco/velocity.py", "leaderboard/table.py"):
        assert module in files, module


@pytest.mark.parametrize("row", ROWS, ids=lambda r: f"{r['id']}-{r['file']}")
def test_every_row_can_be_planted_and_names_existing_tests(row):
    assert mutate.check_row(row) is None, mutate.check_row(row)
    assert row["bug"] and row["tests"]
    for test in row["tests"]:
        path, _, name = test.partition("::")
        assert (REPO / path).exists(), test
        if name:
            defined = {n.name for n in ast.walk(ast.parse((REPO / path).read_text())) if isinstance(n, ast.FunctionDef)}
            assert name.split("[")[0] in defined, test


def test_docs_show_the_table_as_it_is():
    text = (REPO / "docs" / "testing.md").read_text()
    assert mutate.markdown(ROWS) in text, "regenerate with: python tests/mutate.py --table"
