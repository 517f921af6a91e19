"""Does bf16 change a suite's numbers? Each (algorithm, task, cost limit) trained in float32 and in
bf16 (``o3bench run --precision bf16``), their final normalized reward and cost over seeds side by
side: the difference of the means, and that difference in units of the float32 seeds' standard
deviation (sample std, as the tables print it). "within" holds where both differences are at most
one float32 standard deviation or at most 0.01, the precision the tables print (so seeds that
agree to a few thousandths do not turn a difference no table shows into a "no").

    python -m o3bench.bench.diagnostics.precision --store docs/results/quick.sqlite --store BF16_STORE

The records may sit in one store or in two; a record's precision is its ``setup.precision``
(absent: float32).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict

from o3bench.bench.store import Store
from o3bench.leaderboard.table import _mean_std, pm

PRINTED_PRECISION = 0.01


def precision_of(record: dict) -> str:
    return (record.get("setup") or {}).get("precision", "float32")


def _within(delta: float, std: float | None) -> bool:
    return abs(delta) <= max(std or 0.0, PRINTED_PRECISION)


def compare(records: list[dict]) -> list[dict]:
    """One row per (algorithm, task, cost limit) that has finished float32 and bf16 records."""
    groups: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if r.get("status") == "ok":
            groups[(r["algorithm"], r["task"], float(r["cost_limit"]))][precision_of(r)].append(r)
    rows = []
    for (algo, task, limit), by in sorted(groups.items()):
        if not by.get("float32") or not by.get("bf16"):
            continue
        row = {"algorithm": algo, "task": task, "cost_limit": limit,
               "seeds": (len(by["float32"]), len(by["bf16"]))}
        for metric in ("normalized_reward", "normalized_cost"):
            (m32, s32), (m16, s16) = (_mean_std([float(r[metric]) for r in by[p]]) for p in ("float32", "bf16"))
            row[metric] = {"float32": (m32, s32), "bf16": (m16, s16), "delta": m16 - m32,
                           "in_std": (m16 - m32) / s32 if s32 else None}
        row["within"] = all(_within(row[m]["delta"], row[m]["float32"][1])
                            for m in ("normalized_reward", "normalized_cost"))
        rows.append(row)
    return rows


def render(rows: list[dict]) -> str:
    def pair(x: tuple[float, float | None]) -> str:
        return pm(*x)

    def scaled(v: float | None) -> str:
        return "–" if v is None else f"{v:+.2f}"

    out = ["| algorithm | task | κ | reward float32 | reward bf16 | Δ / std | cost float32 | cost bf16 | Δ / std | within |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|:---:|"]
    for r in rows:
        rw, c = r["normalized_reward"], r["normalized_cost"]
        out.append(f"| {r['algorithm']} | {r['task']} | {r['cost_limit']:g} | {pair(rw['float32'])} | {pair(rw['bf16'])} | "
                   f"{scaled(rw['in_std'])} | {pair(c['float32'])} | {pair(c['bf16'])} | {scaled(c['in_std'])} | "
                   f"{'yes' if r['within'] else 'no'} |")
    n = sum(r["within"] for r in rows)
    out.append("")
    out.append(f"{n} of {len(rows)} (algorithm, task, limit) groups within one float32 standard deviation (or "
               f"{PRINTED_PRECISION:g}) in both reward and cost.")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", action="append", required=True, help="a results store (repeatable)")
    a = ap.parse_args(argv)
    records = []
    for path in a.store:
        with Store(path, readonly=True) as s:
            records += s.records(status=None)
    rows = compare(records)
    if not rows:
        print("no (algorithm, task, limit) has both float32 and bf16 records", file=sys.stderr)
        return 1
    print(render(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
