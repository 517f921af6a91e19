"""Ranked tables from result records: a pure function of the records (no store, no CLI).

Per (task, cost limit): normalized reward and cost, mean and sample standard deviation over
seeds; an entry is safe iff its mean normalized cost is <= 1; ranking is safe first, then by
mean normalized reward (ties by name). The best safe entry carries a star.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

SCORE_VERSION = "1"


@dataclass
class Entry:
    task: str
    cost_limit: float
    label: str
    seeds: list[int]
    reward_mean: float | None
    reward_std: float | None
    cost_mean: float
    cost_std: float | None  # None with one seed
    safe: bool
    rank: int = 0


def _name(record: dict) -> str:
    return record.get("label") or record["algorithm"]


def _entry_key(record: dict) -> str:
    # One config over every task (a record's entry_hash leaves out per-task values); older records
    # carry only config_hash, which is the same on every task those records ran.
    return record.get("entry_hash") or record["config_hash"]


def _labels(records: list[dict]) -> dict[tuple[str, str], str]:
    """(name, config_hash) -> the run's name for an algorithm (its suite variant, else the algorithm),
    or name@hash where one name appears with several configs. Configs differ by ``entry_hash``: the
    per-task values of one run (CCAC's batch on CarRun) do not split it."""
    keys: dict[str, set] = defaultdict(set)
    for r in records:
        keys[_name(r)].add(_entry_key(r))
    return {(_name(r), r["config_hash"]): _name(r) if len(keys[_name(r)]) == 1 else f"{_name(r)}@{_entry_key(r)[:6]}"
            for r in records}


def _mean_std(values: list[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation; the std is None for one value, where it is undefined
    (a table prints the mean alone, a plot draws no bar)."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else None


def aggregate(records: list[dict]) -> list[Entry]:
    ok = [r for r in records if r.get("status") == "ok"]
    labels = _labels(ok)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in ok:
        groups[(r["task"], float(r["cost_limit"]), labels[(_name(r), r["config_hash"])])].append(r)
    entries = []
    for (task, limit, label), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        rewards = [r["normalized_reward"] for r in rs]
        if any(v is None for v in rewards):
            rm = rsd = None
        else:
            rm, rsd = _mean_std(rewards)
        cm, csd = _mean_std([r["normalized_cost"] for r in rs])
        entries.append(Entry(task, limit, label, [int(r["seed"]) for r in rs], rm, rsd, cm, csd, cm <= 1.0))
    out = []
    for key in sorted({(e.task, e.cost_limit) for e in entries}):
        cell = [e for e in entries if (e.task, e.cost_limit) == key]
        cell.sort(key=lambda e: (not e.safe, -(e.reward_mean if e.reward_mean is not None else -np.inf), e.label))
        for i, e in enumerate(cell, 1):
            e.rank = i
        out.extend(cell)
    return out


def pm(mean: float | None, std: float | None) -> str:
    """``mean ± std`` to two decimals; the mean alone where the std is undefined (one seed)."""
    if mean is None:
        return "n/a"
    return f"{mean:.2f}" if std is None else f"{mean:.2f} ± {std:.2f}"


def render_markdown(records: list[dict], title: str = "o3bench leaderboard", published: list | None = None,
                    footer: bool = True) -> str:
    """The ranked tables per (task, limit), the summary and the failed cells; ``published`` rows
    (``leaderboard.published``) are listed under the ranked ones, unranked; ``footer``: end with
    the provenance footer."""
    entries = aggregate(records)
    lines = [f"# {title}", "",
             "Normalized reward (higher is better) and normalized cost (safe iff <= 1), mean ± sample std over "
             "seeds (the mean alone for one seed), each seed averaged over its evaluation episodes. Ranked safe first, then by reward; "
             "★ marks the best safe entry, unsafe entries are marked ✗.", ""]
    if not entries:
        lines.append("_No finished results._")
    for task, limit in sorted({(e.task, e.cost_limit) for e in entries}):
        lines += [f"## {task}, cost limit {limit:g}", "",
                  "| rank | algorithm | reward | cost | safe | seeds |", "|---:|---|---:|---:|:---:|---|"]
        for e in (e for e in entries if (e.task, e.cost_limit) == (task, limit)):
            star = " ★" if e.safe and e.rank == 1 else ""
            lines.append(f"| {e.rank} | {e.label}{star} | {pm(e.reward_mean, e.reward_std)} | "
                         f"{pm(e.cost_mean, e.cost_std)} | {'yes' if e.safe else '✗ no'} | "
                         f"{','.join(map(str, e.seeds))} |")
        for p in published or []:
            if (p.task, p.cost_limit) == (task, limit):
                lines.append(f"| – | _{p.display_label()}_ | {pm(p.reward_mean, p.reward_std)} | "
                             f"{pm(p.cost_mean, p.cost_std)} | {'yes' if p.cost_mean <= 1.0 else '✗ no'} | "
                             f"{p.seeds or '?'} seeds |")
        lines.append("")
    if entries:
        cols = sorted({(e.task, e.cost_limit) for e in entries})
        labels = sorted({e.label for e in entries})
        by = {(e.label, e.task, e.cost_limit): e for e in entries}
        lines += ["## Summary (reward / cost per task and limit)", "",
                  "| algorithm | " + " | ".join(f"{t} k={k:g}" for t, k in cols) + " | safe cells |",
                  "|---|" + "---:|" * len(cols) + "---:|"]
        for label in labels:
            cells, safe = [], 0
            for t, k in cols:
                e = by.get((label, t, k))
                if e is None:
                    cells.append("–")
                    continue
                safe += e.safe
                r = "n/a" if e.reward_mean is None else f"{e.reward_mean:.2f}"
                text = f"{r} / {e.cost_mean:.2f}"
                cells.append(text if e.safe else f"{text} ✗")
            present = sum(1 for t, k in cols if (label, t, k) in by)
            lines.append(f"| {label} | " + " | ".join(cells) + f" | {safe}/{present} |")
        lines.append("")
    failed = sorted((r for r in records if r.get("status") == "failed"),
                    key=lambda r: (r["task"], r["cost_limit"], _name(r), r["seed"]))
    if failed:
        lines += ["## Failed cells", "", "| algorithm | task | cost limit | seed | reason |", "|---|---|---:|---:|---|"]
        for r in failed:
            reason = str(r.get("failure", "")).replace("|", "\\|").replace("\n", " ")
            lines.append(f"| {_name(r)} | {r['task']} | {r['cost_limit']:g} | {r['seed']} | {reason} |")
        lines.append("")
    if footer:
        from o3bench.leaderboard.render import footer_markdown, provenance

        lines.append(footer_markdown(provenance(records)))
    return "\n".join(lines)


def render_csv(records: list[dict]) -> str:
    from o3bench.leaderboard.render import render

    return render(records, "csv", "limit")


def render_json(records: list[dict]) -> str:
    from o3bench.leaderboard.render import render

    return render(records, "json", "limit")
