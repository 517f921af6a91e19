"""The field's table layouts, as neutral tables that the Markdown, LaTeX and HTML writers render.

- ``limit``: o3bench's own, one ranked table per (task, cost limit κ) (``table.aggregate``).
- ``dsrl``: DSRL's (Liu et al. 2023) layout: a row per task, a column per algorithm, each cell the
  normalized reward / cost averaged over the task's cost limits (per seed, then mean ± sample std
  over seeds); safe cells bold, unsafe grey, the best safe cell of each task highlighted.
- ``o3srl``: O3SRL's (NeurIPS 2025, Table 2) layout: one κ, a row per task, reward and cost
  columns per algorithm, mean ± sample std over seeds.
- ``summary``: one row per algorithm across every (task, κ) it ran: safe cells, mean reward, mean
  cost and mean safety-gated reward, ranked safe first overall.
- ``budget``: how much of each budget an entry spends (the O3SRL rebuttal's unnormalized table): a
  row per (task, algorithm), per κ the normalized reward and the mean episode cost in cost units.

Published rows (``published.py``) appear under their own label, never ranked nor highlighted.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from o3bench.leaderboard.table import Entry, _labels, _mean_std, _name, aggregate, pm

LAYOUTS = ("limit", "dsrl", "o3srl", "summary", "budget")


@dataclass
class Cell:
    text: str
    style: str | None = None  # "safe", "unsafe", "best" (the best safe of its group), "published"
    sort: float | str | None = None  # what a sortable table orders by (text where None)


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[Cell]]
    notes: list[str] = field(default_factory=list)
    numeric: list[bool] = field(default_factory=list)  # per column: right-aligned numbers


@dataclass
class TaskAverage:
    """One entry of the DSRL layout: a label on a task, averaged over the task's cost limits."""
    task: str
    label: str
    limits: list[float]
    seeds: list[int]
    reward_mean: float | None
    reward_std: float | None
    cost_mean: float
    cost_std: float | None  # None with one seed
    safe: bool
    complete: bool  # ran at every limit of the task
    best: bool = False


@dataclass
class BudgetEntry:
    """One entry of the budget layout: a label on a task at one κ, its cost in cost units."""
    task: str
    label: str
    cost_limit: float
    seeds: list[int]
    reward_mean: float | None
    reward_std: float | None
    episode_cost_mean: float  # mean over seeds of the seed's mean episode cost (not divided by κ)
    episode_cost_std: float | None  # None with one seed
    normalized_cost: float
    safe: bool
    best: bool  # the best safe entry of its (task, κ)


@dataclass
class SummaryRow:
    label: str
    rank: int
    cells: int
    safe_cells: int
    reward_mean: float | None
    cost_mean: float
    gated_mean: float | None  # mean over cells of (reward if safe else 0)


def _style(safe: bool, best: bool) -> str:
    return "best" if best else ("safe" if safe else "unsafe")


def task_averages(records: list[dict]) -> list[TaskAverage]:
    ok = [r for r in records if r.get("status") == "ok"]
    names = _labels(ok)
    task_limits: dict[str, set[float]] = defaultdict(set)
    runs: dict[tuple[str, str], dict[int, dict[float, dict]]] = defaultdict(lambda: defaultdict(dict))
    for r in ok:
        limit = float(r["cost_limit"])
        task_limits[r["task"]].add(limit)
        runs[(r["task"], names[(_name(r), r["config_hash"])])][int(r["seed"])][limit] = r
    out = []
    for (task, label), by_seed in sorted(runs.items()):
        limits = sorted({k for per in by_seed.values() for k in per})
        # A seed enters only with every limit the label ran on that task: each seed's average is
        # then over the same limits.
        seeds = sorted(s for s, per in by_seed.items() if set(per) == set(limits))
        if not seeds:
            continue
        per_seed_r = [[by_seed[s][k]["normalized_reward"] for k in limits] for s in seeds]
        per_seed_c = [float(np.mean([by_seed[s][k]["normalized_cost"] for k in limits])) for s in seeds]
        if any(v is None for row in per_seed_r for v in row):
            rm = rsd = None
        else:
            rm, rsd = _mean_std([float(np.mean(row)) for row in per_seed_r])
        cm, csd = _mean_std(per_seed_c)
        out.append(TaskAverage(task, label, limits, seeds, rm, rsd, cm, csd, cm <= 1.0,
                               set(limits) == task_limits[task]))
    for task in {a.task for a in out}:
        eligible = [a for a in out if a.task == task and a.safe and a.complete and a.reward_mean is not None]
        if eligible:
            max(eligible, key=lambda a: (a.reward_mean, [-ord(c) for c in a.label])).best = True
    return out


def summary_rows(records: list[dict]) -> list[SummaryRow]:
    by_label: dict[str, list[Entry]] = defaultdict(list)
    for e in aggregate(records):
        by_label[e.label].append(e)
    rows = []
    for label, es in by_label.items():
        rewards = [e.reward_mean for e in es]
        known = None not in rewards
        rows.append(SummaryRow(label, 0, len(es), sum(e.safe for e in es),
                               float(np.mean(rewards)) if known else None,
                               float(np.mean([e.cost_mean for e in es])),
                               float(np.mean([e.reward_mean if e.safe else 0.0 for e in es])) if known else None))
    # Safe first overall: the share of safe cells, then the mean gated reward, then the name.
    rows.sort(key=lambda s: (-s.safe_cells / s.cells, -(s.gated_mean if s.gated_mean is not None else -np.inf),
                             s.label))
    for i, s in enumerate(rows, 1):
        s.rank = i
    return rows


def _published_cell(p) -> list[Cell]:
    return [Cell(p.display_label(), "published")]


def limit_tables(records: list[dict], published: list | None = None) -> list[Table]:
    entries = aggregate(records)
    tables = []
    for task, limit in sorted({(e.task, e.cost_limit) for e in entries}):
        rows = []
        for e in (e for e in entries if (e.task, e.cost_limit) == (task, limit)):
            style = _style(e.safe, e.safe and e.rank == 1)
            rows.append([Cell(str(e.rank), None, e.rank), Cell(e.label + (" ★" if style == "best" else ""), style, e.label),
                         Cell(pm(e.reward_mean, e.reward_std), style, e.reward_mean),
                         Cell(pm(e.cost_mean, e.cost_std), style, e.cost_mean),
                         Cell("yes" if e.safe else "✗ no", style, int(e.safe)),
                         Cell(",".join(map(str, e.seeds)), None, len(e.seeds))])
        for p in published or []:
            if p.task == task and p.cost_limit == limit:
                rows.append([Cell("–", "published", None), *_published_cell(p),
                             Cell(pm(p.reward_mean, p.reward_std), "published", p.reward_mean),
                             Cell(pm(p.cost_mean, p.cost_std), "published", p.cost_mean),
                             Cell("yes" if p.cost_mean <= 1 else "✗ no", "published", int(p.cost_mean <= 1)),
                             Cell(f"{p.seeds} (published)" if p.seeds else "published", "published", p.seeds)])
        tables.append(Table(f"{task}, cost limit {limit:g}", ["rank", "algorithm", "reward", "cost", "safe", "seeds"],
                            rows, numeric=[True, False, True, True, False, False]))
    return tables


def dsrl_table(records: list[dict], published: list | None = None) -> Table:
    averages = task_averages(records)
    labels = sorted({a.label for a in averages})
    pubs = [p for p in published or [] if p.limits]
    pub_labels = sorted({p.display_label() for p in pubs})
    tasks = sorted({a.task for a in averages} | {p.task for p in pubs})
    by = {(a.task, a.label): a for a in averages}
    rows = []
    for task in tasks:
        limits = sorted({k for a in averages if a.task == task for k in a.limits})
        row = [Cell(task, None, task), Cell(", ".join(f"{k:g}" for k in limits) or "–")]
        for label in labels:
            a = by.get((task, label))
            if a is None:
                row.append(Cell("–"))
                continue
            reward = "n/a" if a.reward_mean is None else f"{a.reward_mean:.2f}"
            text = f"{reward} / {a.cost_mean:.2f}" + ("" if a.complete else " †") + (" ★" if a.best else "")
            row.append(Cell(text, _style(a.safe, a.best), a.reward_mean if a.safe else -1.0))
        for label in pub_labels:
            p = next((p for p in pubs if p.task == task and p.display_label() == label), None)
            row.append(Cell("–") if p is None else
                       Cell(f"{pm(p.reward_mean, None)} / {p.cost_mean:.2f}", "published", p.reward_mean))
        rows.append(row)
    notes = ["Each cell: normalized reward / normalized cost, per seed averaged over the task's cost limits "
             "(the limits column), then the mean over seeds. Safe (cost ≤ 1) bold, unsafe grey, ★ the best safe "
             "per task."]
    if any(not a.complete for a in averages):
        notes.append("† ran on only some of the task's limits: averaged over those, never highlighted.")
    if pub_labels:
        notes.append("Columns marked published are the papers' numbers on DSRL's data, averaged over the papers' "
                     "own limits; never ranked or highlighted.")
    return Table("Per task, averaged over the cost limits (DSRL's layout)", ["task", "limits", *labels, *pub_labels],
                 rows, notes, numeric=[False, False] + [True] * (len(labels) + len(pub_labels)))


def default_kappa(records: list[dict]) -> float | None:
    limits = sorted({float(r["cost_limit"]) for r in records if r.get("status") == "ok"})
    return limits[0] if limits else None


def o3srl_table(records: list[dict], kappa: float | None = None, published: list | None = None) -> Table:
    kappa = default_kappa(records) if kappa is None else float(kappa)
    entries = [e for e in aggregate(records) if e.cost_limit == kappa]
    labels = sorted({e.label for e in entries})
    pubs = [p for p in published or [] if p.cost_limit == kappa]
    pub_labels = sorted({p.display_label() for p in pubs})
    by = {(e.task, e.label): e for e in entries}
    tasks = sorted({e.task for e in entries} | {p.task for p in pubs})
    rows = []
    for task in tasks:
        row = [Cell(task, None, task)]
        for label in labels:
            e = by.get((task, label))
            if e is None:
                row += [Cell("–"), Cell("–")]
                continue
            style = _style(e.safe, e.safe and e.rank == 1)
            star = " ★" if style == "best" else ""
            row += [Cell(pm(e.reward_mean, e.reward_std) + star, style, e.reward_mean),
                    Cell(pm(e.cost_mean, e.cost_std), style, e.cost_mean)]
        for label in pub_labels:
            p = next((p for p in pubs if p.task == task and p.display_label() == label), None)
            row += ([Cell("–"), Cell("–")] if p is None else
                    [Cell(pm(p.reward_mean, p.reward_std), "published", p.reward_mean),
                     Cell(pm(p.cost_mean, p.cost_std), "published", p.cost_mean)])
        rows.append(row)
    header = ["task"] + [f"{label} {m}" for label in [*labels, *pub_labels] for m in ("reward", "cost")]
    kappa_text = "–" if kappa is None else f"{kappa:g}"
    return Table(f"Cost limit κ = {kappa_text} (O3SRL's layout)", header, rows,
                 [f"Normalized reward and cost at κ = {kappa_text}, mean ± sample std over seeds (the mean "
                  "alone for one seed); safe bold, unsafe "
                  "grey, the best safe per task highlighted."],
                 numeric=[False] + [True] * (len(header) - 1))


def budget_entries(records: list[dict]) -> list[BudgetEntry]:
    ok = [r for r in records if r.get("status") == "ok"]
    names = _labels(ok)
    spent: dict[tuple, list[tuple[int, float]]] = defaultdict(list)
    for r in ok:
        key = (r["task"], float(r["cost_limit"]), names[(_name(r), r["config_hash"])])
        spent[key].append((int(r["seed"]), float(r["mean_cost"])))
    out = []
    for e in aggregate(records):
        cm, csd = _mean_std([c for _, c in sorted(spent[(e.task, e.cost_limit, e.label)])])
        out.append(BudgetEntry(e.task, e.label, e.cost_limit, e.seeds, e.reward_mean, e.reward_std, cm, csd,
                               e.cost_mean, e.safe, e.safe and e.rank == 1))
    return out


def budget_table(records: list[dict], published: list | None = None) -> Table:
    entries = budget_entries(records)
    limits = sorted({e.cost_limit for e in entries})
    pubs = [p for p in published or [] if p.cost_limit in limits]
    by = {(e.task, e.label, e.cost_limit): e for e in entries}
    rows = []
    for task, label in sorted({(e.task, e.label) for e in entries}):
        row = [Cell(task, None, task), Cell(label, None, label)]
        for k in limits:
            e = by.get((task, label, k))
            if e is None:
                row += [Cell("–"), Cell("–")]
                continue
            style = _style(e.safe, e.best)
            row += [Cell(pm(e.reward_mean, e.reward_std) + (" ★" if e.best else ""), style, e.reward_mean),
                    Cell(pm(e.episode_cost_mean, e.episode_cost_std), style, e.episode_cost_mean)]
        rows.append(row)
    for task, label in sorted({(p.task, p.display_label()) for p in pubs}):
        row = [Cell(task, None, task), Cell(label, "published", label)]
        for k in limits:
            p = next((p for p in pubs if (p.task, p.display_label(), p.cost_limit) == (task, label, k)), None)
            row += ([Cell("–"), Cell("–")] if p is None else  # a published cost is normalized: times κ
                    [Cell(pm(p.reward_mean, p.reward_std), "published", p.reward_mean),
                     Cell(pm(p.cost_mean * k, None if p.cost_std is None else p.cost_std * k), "published",
                          p.cost_mean * k)])
        rows.append(row)
    header = ["task", "algorithm"] + [f"κ={k:g} {m}" for k in limits for m in ("reward", "cost")]
    return Table("Reward and episode cost at each cost limit (budget use)", header, rows,
                 ["Per κ: the normalized reward and the mean episode cost in the task's cost units (safe iff "
                  "<= κ), mean ± sample std over seeds (the mean alone for one seed): how much of each budget "
                  "an entry spends. Safe bold, unsafe grey, ★ the best safe per task and κ."],
                 numeric=[False, False] + [True] * (len(header) - 2))


def summary_table(records: list[dict]) -> Table:
    rows = []
    for s in summary_rows(records):
        rows.append([Cell(str(s.rank), None, s.rank), Cell(s.label, None, s.label),
                     Cell(f"{s.safe_cells}/{s.cells}", None, s.safe_cells / s.cells),
                     Cell(pm(s.reward_mean, None), None, s.reward_mean), Cell(f"{s.cost_mean:.2f}", None, s.cost_mean),
                     Cell(pm(s.gated_mean, None), None, s.gated_mean)])
    return Table("Summary across tasks", ["rank", "algorithm", "safe cells", "mean reward", "mean cost",
                                          "mean gated reward"], rows,
                 ["Over every (task, κ) cell the algorithm ran, each cell the mean over seeds. Gated reward: the "
                  "cell's reward if it is safe, else 0. Ranked by the share of safe cells, then the mean gated "
                  "reward; algorithms that ran on different cells are not strictly comparable."],
                 numeric=[True, False, True, True, True, True])


def shown_published(records: list[dict], layout: str, kappa: float | None, published: list | None) -> list:
    """The published rows a layout shows (``html``: every layout's)."""
    pubs = published or []
    limits = {float(r["cost_limit"]) for r in records if r.get("status") == "ok"}
    k = default_kappa(records) if kappa is None else float(kappa)
    keep = {"limit": lambda p: p.cost_limit in limits, "o3srl": lambda p: p.cost_limit == k,
            "dsrl": lambda p: bool(p.limits), "summary": lambda p: False, "budget": lambda p: p.cost_limit in limits}
    if layout == "html":
        return [p for p in pubs if any(f(p) for f in keep.values())]
    return [p for p in pubs if keep[layout](p)]


def tables(records: list[dict], layout: str, kappa: float | None = None, published: list | None = None) -> list[Table]:
    if layout == "limit":
        return limit_tables(records, published)
    if layout == "dsrl":
        return [dsrl_table(records, published)]
    if layout == "o3srl":
        return [o3srl_table(records, kappa, published)]
    if layout == "summary":
        return [summary_table(records)]
    if layout == "budget":
        return [budget_table(records, published)]
    raise ValueError(f"unknown layout {layout!r}; one of {', '.join(LAYOUTS)}")


def data_rows(records: list[dict], layout: str, kappa: float | None = None, published: list | None = None) -> list[dict]:
    """The machine-readable rows of a layout (CSV and JSON): raw numbers, no markup."""
    from dataclasses import asdict

    external = {_name(r) for r in records if r.get("external")}

    def kind(label: str) -> str:
        return "external" if label.split("@")[0] in external else "o3bench"

    if layout in ("limit", "o3srl"):
        k = default_kappa(records) if kappa is None else float(kappa)
        rows = [{**asdict(e), "kind": kind(e.label)} for e in aggregate(records)
                if layout == "limit" or e.cost_limit == k]
        for p in published or []:
            if p.cost_limit is not None and (layout == "limit" or p.cost_limit == k):
                rows.append(p.row())
        return rows
    if layout == "dsrl":
        rows = [{**asdict(a), "kind": kind(a.label)} for a in task_averages(records)]
        rows += [p.row() for p in published or [] if p.limits]
        return rows
    if layout == "summary":
        return [{**asdict(s), "kind": kind(s.label)} for s in summary_rows(records)]
    if layout == "budget":
        rows = [{**asdict(b), "kind": kind(b.label)} for b in budget_entries(records)]
        limits = {b["cost_limit"] for b in rows}
        return rows + [{**p.row(), "episode_cost_mean": p.cost_mean * p.cost_limit}
                       for p in published or [] if p.cost_limit in limits]
    raise ValueError(f"unknown layout {layout!r}; one of {', '.join(LAYOUTS)}")
