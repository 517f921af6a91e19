"""Plant the one-line bugs of ``tests/mutations.toml`` one at a time and check that a test fails on each.

    python tests/mutate.py                  # every row: plant, run its tests, restore
    python tests/mutate.py --file bench/store.py
    python tests/mutate.py --id 12 --tests tests/test_harness.py   # which tests of a file catch row 12?
    python tests/mutate.py --table          # the Markdown table of docs/testing.md

A row is caught when pytest, run on the row's ``tests`` only, exits with status 1 (tests ran and at
least one failed). A collection error (status 2) or a row whose ``find`` text no longer occurs exactly
once in its file is reported as broken, not as caught. The source file is restored after every row,
even when the run is interrupted. See docs/testing.md.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TABLE = Path(__file__).resolve().parent / "mutations.toml"


def load(path: Path = TABLE) -> list[dict]:
    rows = tomllib.loads(path.read_text())["mutation"]
    for i, row in enumerate(rows, 1):
        row["id"] = i
    return rows


def check_row(row: dict, repo: Path = REPO) -> str | None:
    """Why a row cannot be planted (None if it can)."""
    path = repo / row["file"]
    if not path.exists():
        return f"{row['file']}: no such file"
    n = path.read_text().count(row["find"])
    if n != 1:
        return f"{row['file']}: the text to replace occurs {n} times (needs exactly 1): {row['find']!r}"
    if row["find"] == row["replace"]:
        return "find and replace are the same text"
    return None


def plant_and_run(row: dict, tests: list[str] | None = None, repo: Path = REPO) -> tuple[str, list[str]]:
    """('caught' | 'MISSED' | 'broken: ...', failing test ids)."""
    problem = check_row(row, repo)
    if problem:
        return f"broken: {problem}", []
    path = repo / row["file"]
    original = path.read_text()
    env = {**os.environ, "PYTHONPATH": str(repo) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        path.write_text(original.replace(row["find"], row["replace"]))
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf",
                               *(tests or row["tests"])], cwd=repo, env=env, capture_output=True, text=True)
    finally:
        path.write_text(original)
    failing = re.findall(r"^FAILED (\S+)", proc.stdout, flags=re.M)
    if proc.returncode == 1:
        return "caught", failing
    if proc.returncode == 0:
        return "MISSED", []
    tail = (proc.stdout + proc.stderr).strip().splitlines()[-3:]
    return f"broken: pytest exited {proc.returncode}: {' / '.join(tail)}", []


def _cell(text: str) -> str:
    if not text.strip():
        return "*(line removed)*"
    return "`" + " ".join(text.split()).replace("|", "\\|") + "`"


def markdown(rows: list[dict]) -> str:
    lines = ["| # | file | planted bug: line before → after | what goes wrong | caught by |",
             "|---:|---|---|---|---|"]
    for r in rows:
        tests = "<br>".join(f"`{t.removeprefix('tests/')}`" for t in r["tests"])
        lines.append(f"| {r['id']} | `{r['file']}` | {_cell(r['find'])} → {_cell(r['replace'])} | {r['bug']} | "
                     f"{tests} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--file", help="only the rows planted in this source file")
    ap.add_argument("--id", type=int, action="append", help="only this row (repeatable)")
    ap.add_argument("--tests", nargs="+", help="run these tests instead of the rows' own (to find what catches)")
    ap.add_argument("--table", action="store_true", help="print the Markdown table and exit")
    args = ap.parse_args(argv)
    rows = load()
    if args.table:
        sys.stdout.write(markdown(rows))
        return 0
    if args.file:
        rows = [r for r in rows if r["file"] == args.file]
    if args.id:
        rows = [r for r in rows if r["id"] in args.id]
    bad = 0
    for row in rows:
        verdict, failing = plant_and_run(row, args.tests)
        bad += verdict != "caught"
        shown = ", ".join(f.removeprefix("tests/") for f in failing[:4]) + (" ..." if len(failing) > 4 else "")
        print(f"{row['id']:3d} {verdict:8s} {row['file']}: {row['bug']}" + (f"  [{shown}]" if shown else ""),
              flush=True)
    print(f"{len(rows) - bad}/{len(rows)} planted bugs caught")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
