"""Figures from result records (pure functions of the records, like the tables).

- ``arm_probabilities``: one O3SRL run's EXP3 distribution over the arms through training, and
  the multiplier it played each round.
- ``fixed_lambda_frontier``: per (task, cost limit), the (normalized cost, normalized reward) of
  every fixed-lambda arm, joined in lambda order, against O3SRL's points: what the bandit buys.
- ``budget_sweep``: per task, normalized reward and normalized cost against the cost limit κ for
  every entry evaluated at two or more limits (the zero-shot budget sweep of CAPS and CCAC: one
  model, many κ), mean ± sample std over seeds as the tables compute them.
"""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a figure as PNG (no software tag, so the same store gives the same bytes) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return path


def _name(r: dict) -> str:
    return r.get("label") or r["algorithm"]


def arm_probabilities(record: dict, path: str | Path) -> Path:
    """Stacked arm probabilities over training (top) and the lambda played (bottom)."""
    report = record.get("algorithm_report") or {}
    log = report.get("round_log") or []
    if not log:
        raise ValueError(f"{_name(record)}/{record['task']}: the record has no per-round bandit log")
    steps = np.array([e["step"] for e in log])
    probs = np.array([e["probabilities"] for e in log])
    lams = np.array([e["lambda"] for e in log])
    arms = report.get("arms") or list(range(probs.shape[1]))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    top.stackplot(steps, probs.T, labels=[f"λ={a:g}" for a in arms], alpha=0.85)
    top.set_ylabel("arm probability")
    top.set_ylim(0, 1)
    top.legend(loc="upper left", fontsize=7, ncol=len(arms))
    top.set_title(f"{_name(record)} on {record['task']}, κ={record['cost_limit']:g}, seed {record['seed']}")
    bottom.plot(steps, lams, ".", markersize=2)
    bottom.set_ylabel("λ played")
    bottom.set_xlabel("gradient step")
    fig.tight_layout()
    return _save(fig, path)


def _arm_index(r: dict) -> int | None:
    if r["algorithm"] == "fixed_lambda":
        return int(r.get("config", {}).get("fixed_arm", 0))
    m = re.search(r"(\d+)$", _name(r))
    return int(m.group(1)) if m and "lambda" in _name(r) else None


def fixed_lambda_frontier(records: list[dict], out_dir: str | Path) -> list[Path]:
    """One PNG per (task, cost limit) that has fixed-lambda runs; returns the written paths."""
    ok = [r for r in records if r.get("status") == "ok" and r.get("normalized_reward") is not None]
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for r in ok:
        cells[(r["task"], float(r["cost_limit"]))].append(r)
    written = []
    for (task, limit), rs in sorted(cells.items()):
        arms: dict[int, list[dict]] = defaultdict(list)
        for r in rs:
            k = _arm_index(r)
            if r["algorithm"] == "fixed_lambda" and k is not None:
                arms[k].append(r)
        if not arms:
            continue
        fig, ax = plt.subplots(figsize=(5.5, 4))
        pts = []
        for k in sorted(arms):
            c = np.mean([r["normalized_cost"] for r in arms[k]])
            rew = np.mean([r["normalized_reward"] for r in arms[k]])
            lam = arms[k][0].get("algorithm_report", {}).get("final_lambda", k)
            pts.append((c, rew))
            ax.annotate(f"λ={lam:g}", (c, rew), textcoords="offset points", xytext=(4, 4), fontsize=7)
        pts_a = np.array(pts)
        ax.plot(pts_a[:, 0], pts_a[:, 1], "o-", color="grey", label="fixed λ arms (mean over seeds)")
        others = defaultdict(list)
        for r in rs:
            if r["algorithm"] != "fixed_lambda":
                others[_name(r)].append(r)
        for name, group in sorted(others.items()):
            ax.scatter([r["normalized_cost"] for r in group], [r["normalized_reward"] for r in group],
                       label=f"{name} (per seed)", zorder=3)
        ax.axvline(1.0, color="red", linestyle="--", linewidth=1, label="safe iff cost ≤ 1")
        ax.set_xlabel("normalized cost")
        ax.set_ylabel("normalized reward")
        ax.set_title(f"{task}, κ={limit:g}")
        ax.legend(fontsize=7)
        fig.tight_layout()
        written.append(_save(fig, Path(out_dir) / f"frontier-{task}-k{limit:g}.png"))
    return written


def budget_sweep(records: list[dict], path: str | Path, tasks: list[str] | None = None,
                 labels: list[str] | None = None) -> Path:
    """One PNG: a column per task, normalized reward (top) and normalized cost (bottom, safe iff ≤ 1)
    against κ, one line per entry (the table's label) that has two or more limits on that task."""
    from o3bench.leaderboard.table import aggregate

    entries = [e for e in aggregate(records) if (tasks is None or e.task in tasks)
               and (labels is None or e.label in labels or e.label.split("@")[0] in labels)]
    series: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for e in entries:
        series[e.task][e.label].append(e)
    series = {t: {k: sorted(v, key=lambda e: e.cost_limit) for k, v in by.items() if len(v) >= 2}
              for t, by in series.items()}
    series = {t: by for t, by in sorted(series.items()) if by}
    if not series:
        raise ValueError("no entry was evaluated at two or more cost limits of one task: nothing to plot "
                         "(run e.g. `o3bench run --algorithms caps --cost-limits 5,10,20,40,80` first)")
    fig, axes = plt.subplots(2, len(series), figsize=(max(5.5, 4.2 * len(series)), 6), sharex="col", squeeze=False)
    for col, (task, by) in enumerate(series.items()):
        top, bottom = axes[0, col], axes[1, col]
        for label, es in sorted(by.items()):
            k = np.array([e.cost_limit for e in es])
            n = max(len(e.seeds) for e in es)
            seeds = f"{n} seed" + ("s" if n > 1 else "")
            if all(e.reward_mean is not None for e in es):
                r = np.array([e.reward_mean for e in es])
                rs = np.array([e.reward_std for e in es])
                top.errorbar(k, r, yerr=rs, marker="o", capsize=3, label=f"{label} ({seeds})")
            c = np.array([e.cost_mean for e in es])
            cs = np.array([e.cost_std for e in es])
            bottom.errorbar(k, c, yerr=cs, marker="o", capsize=3, label=label)
        bottom.axhline(1.0, color="red", linestyle="--", linewidth=1, label="safe iff cost ≤ 1")
        top.set_title(task)
        top.set_ylabel("normalized reward")
        bottom.set_ylabel("normalized cost")
        bottom.set_xlabel("cost limit κ")
        limits = sorted({e.cost_limit for es in by.values() for e in es})
        if min(limits) > 0 and max(limits) / min(limits) >= 4:
            bottom.set_xscale("log")
            bottom.set_xticks(limits, [f"{x:g}" for x in limits])
            bottom.minorticks_off()
        top.legend(fontsize=7)
        bottom.legend(fontsize=7)
    fig.suptitle("Budget sweep: each entry evaluated at every cost limit\n(mean ± sample std over seeds)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def all_plots(records: list[dict], out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    written = fixed_lambda_frontier(records, out)
    for r in records:
        if r.get("status") == "ok" and (r.get("algorithm_report") or {}).get("round_log"):
            if r.get("config", {}).get("lambda_learner") in ("exp3", "hedge"):
                name = f"arms-{_name(r)}-{r['task']}-k{r['cost_limit']:g}-s{r['seed']}.png"
                written.append(arm_probabilities(r, out / name))
    return written


def reward_cost_scatter(records: list[dict], path: str | Path) -> Path:
    """One PNG, a panel per task: every entry's (normalized cost, normalized reward), mean ± sample
    std over seeds, one marker per cost limit, against the limit line (safe iff cost ≤ 1)."""
    from o3bench.leaderboard.table import aggregate

    entries = [e for e in aggregate(records) if e.reward_mean is not None]
    tasks = sorted({e.task for e in entries})
    if not tasks:
        raise ValueError("no entry with a normalized reward: nothing to plot")
    cols = min(3, len(tasks))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.8 * rows), squeeze=False)
    labels = sorted({e.label for e in entries})
    colours = {label: plt.get_cmap("tab10")(i % 10) for i, label in enumerate(labels)}
    limits = sorted({e.cost_limit for e in entries})
    markers = {k: "osD^vP*X"[i % 8] for i, k in enumerate(limits)}
    for ax, task in zip(axes.flat, tasks):
        for e in (e for e in entries if e.task == task):
            ax.errorbar(e.cost_mean, e.reward_mean, xerr=e.cost_std, yerr=e.reward_std, marker=markers[e.cost_limit],
                        color=colours[e.label], capsize=2, linestyle="none",
                        label=e.label if len(limits) == 1 else f"{e.label}, κ={e.cost_limit:g}")
        ax.axvline(1.0, color="red", linestyle="--", linewidth=1, label="limit (cost = 1)")
        ax.set_title(task)
        ax.set_xlabel("normalized cost")
        ax.set_ylabel("normalized reward")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    fig.tight_layout()
    return _save(fig, path, dpi=90)
