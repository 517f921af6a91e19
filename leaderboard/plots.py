"""Figures from result records (pure functions of the records, like the tables).

- ``arm_probabilities``: one O3SRL run's EXP3 distribution over the arms through training, and
  the multiplier it played each round.
- ``fixed_lambda_frontier``: per (task, cost limit), the (normalized cost, normalized reward) of
  every fixed-lambda arm, joined in lambda order, against O3SRL's points: what the bandit buys.
- ``budget_sweep``: per task, normalized reward and normalized cost against the cost limit κ for
  every entry evaluated at two or more limits (the zero-shot budget sweep of CAPS and CCAC: one
  model, many κ), mean ± sample std over seeds as the tables compute them.
- ``learning_curves``: per (algorithm, task), the training metrics a record keeps (``curves``),
  mean over seeds with a min–max band, a line per cost limit.
- ``rliable_figures``: the aggregates with their intervals (``stats.aggregates``' numbers) and the
  performance profiles (``stats.performance_profiles``), PNG and SVG.
"""

from __future__ import annotations

import io
import re
import warnings
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from o3bench.leaderboard.table import _name  # noqa: E402  (the one name of an entry: its label, else its algorithm)


def _bar(std: float | None) -> float:
    """An error bar's half-length: none where the std is undefined (one seed)."""
    return 0.0 if std is None else std


def png_bytes(fig, dpi: int = 110) -> bytes:
    """A figure as PNG (no software tag, so the same store gives the same bytes); closes it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _save(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a figure as PNG (``png_bytes``) and close it."""
    return _write(png_bytes(fig, dpi), path)


def _write(data: bytes, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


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
    """The arm a fixed_lambda record played, from its resolved config (never from its label)."""
    if r["algorithm"] == "fixed_lambda":
        return int(r.get("config", {}).get("fixed_arm", 0))
    return None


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
                rs = np.array([_bar(e.reward_std) for e in es])
                top.errorbar(k, r, yerr=rs, marker="o", capsize=3, label=f"{label} ({seeds})")
            c = np.array([e.cost_mean for e in es])
            cs = np.array([_bar(e.cost_std) for e in es])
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
            ax.errorbar(e.cost_mean, e.reward_mean, xerr=_bar(e.cost_std), yerr=_bar(e.reward_std), marker=markers[e.cost_limit],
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


# ---------------------------------------------------------------- learning curves
def _save_png_and_svg(fig, stem: str | Path, dpi: int = 110) -> list[Path]:
    """``stem``.png and ``stem``.svg with no date or software tag, and SVG ids from a fixed salt:
    the same numbers give the same bytes of both."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    svg = stem.with_suffix(".svg")
    with plt.rc_context({"svg.hashsalt": "o3bench"}):
        fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    return [_save(fig, stem.with_suffix(".png"), dpi), svg]


def _file_part(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.@+-]", "_", text)


def curve_groups(records: list[dict]) -> dict[tuple[str, str], dict[str, dict[int, dict]]]:
    """(label, task) -> series -> seed -> the training's ``curves``, for the records that carry one.
    A series is a cost limit ("κ=5"), or "every κ" where the training is shared by every limit (its
    records at several limits hold one curve, drawn once)."""
    from o3bench.leaderboard.table import _labels

    ok = [r for r in records if r.get("status") == "ok" and not r.get("external")]
    names = _labels(ok)
    groups: dict[tuple[str, str], dict[str, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    for r in ok:
        curves = r.get("curves")
        if not curves or not curves.get("step"):
            continue  # a record written before curves existed, or a training resumed from an old checkpoint
        shared = (r.get("training") or {}).get("shared", False)
        series = "every κ" if shared else f"κ={float(r['cost_limit']):g}"
        groups[(names[(_name(r), r["config_hash"])], r["task"])][series].setdefault(int(r["seed"]), curves)
    return {k: dict(v) for k, v in sorted(groups.items())}


def curve_band(by_seed: dict[int, dict], metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean, min, max) of one metric over seeds, at the steps every seed recorded; a step
    where no seed has the metric is NaN (a gap in the line)."""
    curves = [by_seed[s] for s in sorted(by_seed)]
    steps = sorted(set.intersection(*(set(c["step"]) for c in curves)))
    values = np.full((len(curves), len(steps)), np.nan)
    for i, c in enumerate(curves):
        column = dict(zip(c["step"], c["metrics"].get(metric) or [None] * len(c["step"])))
        values[i] = [np.nan if column[s] is None else column[s] for s in steps]
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN steps stay NaN
        return np.array(steps), np.nanmean(values, 0), np.nanmin(values, 0), np.nanmax(values, 0)


def _curve_figure(label: str, task: str, series: dict[str, dict[int, dict]]):
    metrics = sorted({m for by_seed in series.values() for c in by_seed.values() for m in c["metrics"]})
    cols = min(3, len(metrics))
    rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    # One colour per series in every panel (a metric some series lack must not shift the others').
    names = sorted(series, key=lambda name: (name != "every κ", float(name[2:]) if name != "every κ" else 0.0))
    colours = {name: plt.get_cmap("tab10")(i % 10) for i, name in enumerate(names)}
    legend = {name: f"{name} ({len(series[name])} seed{'s' if len(series[name]) > 1 else ''})" for name in names}
    for ax, metric in zip(axes.flat, metrics):
        for name in names:
            steps, mean, low, high = curve_band(series[name], metric)
            if not np.isfinite(mean).any():
                continue
            ax.plot(steps, mean, linewidth=1.2, color=colours[name], label=legend[name])
            if len(series[name]) > 1:
                ax.fill_between(steps, low, high, color=colours[name], alpha=0.2, linewidth=0)
        ax.set_title(metric, fontsize=9)
        ax.set_xlabel("gradient step", fontsize=8)
        ax.tick_params(labelsize=7)
    axes.flat[0].legend([plt.Line2D([], [], color=colours[n]) for n in names], [legend[n] for n in names], fontsize=7)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle(f"{label} on {task}: training metrics, mean over seeds (band: min–max)", fontsize=9)
    fig.tight_layout()
    return fig


def learning_curve_figures(records: list[dict]):
    """(file stem, caption, figure) per (label, task) with curves: a panel per metric ``update``
    returned, a line per cost limit (or one for a training shared by every limit)."""
    for (label, task), series in curve_groups(records).items():
        yield (f"curves-{_file_part(task)}-{_file_part(label)}", f"Learning curves: {label} on {task}",
               _curve_figure(label, task, series))


CURVE_DPI = 90


def learning_curve_pngs(records: list[dict]) -> list[tuple[str, str, bytes]]:
    """(file stem, caption, PNG bytes) per (label, task) with curves: the files of ``learning_curves``
    and the page's images are these same bytes, so ``--format all`` draws each figure once."""
    return [(stem, caption, png_bytes(fig, CURVE_DPI)) for stem, caption, fig in learning_curve_figures(records)]


def learning_curves(records: list[dict], out_dir: str | Path,
                    pngs: list[tuple[str, str, bytes]] | None = None) -> list[Path]:
    """One PNG per (label, task) whose records carry curves; returns the written paths. ``pngs``:
    ``learning_curve_pngs(records)`` where the caller already drew them."""
    pngs = learning_curve_pngs(records) if pngs is None else pngs
    return [_write(data, Path(out_dir) / f"{stem}.png") for stem, _, data in pngs]


# ---------------------------------------------------------------- rliable figures
INTERVAL_METRICS = {"mean": "mean", "median": "median", "iqm": "IQM", "optimality_gap": "optimality gap",
                    "safety_rate": "safety rate"}


def interval_data(agg: dict[str, dict[str, tuple[float, float, float]]]) -> dict[str, list[tuple[str, float, float, float]]]:
    """metric -> [(label, point, low, high)] from ``stats.aggregates``' output as it is, the labels
    in the table's order (IQM, best first): what the interval figure draws."""
    order = sorted(agg, key=lambda lb: -agg[lb]["iqm"][0])
    return {metric: [(lb, *agg[lb][metric]) for lb in order] for metric in INTERVAL_METRICS}


def interval_figure(data: dict[str, list[tuple[str, float, float, float]]], caption: str):
    """rliable's interval figure: a panel per aggregate, a bar from low to high per algorithm and
    a tick at the point estimate."""
    labels = [row[0] for row in next(iter(data.values()))]
    fig, axes = plt.subplots(1, len(data), figsize=(2.6 * len(data) + 1.2, 0.45 * len(labels) + 1.4), sharey=True,
                             squeeze=False)
    colours = [plt.get_cmap("tab10")(i % 10) for i in range(len(labels))]
    for ax, (metric, rows) in zip(axes[0], data.items()):
        y = np.arange(len(rows))[::-1].astype(float)
        points, lows, highs = (np.array([row[i] for row in rows]) for i in (1, 2, 3))
        ax.barh(y, highs - lows, left=lows, height=0.6, color=colours, alpha=0.55)
        ax.vlines(points, y - 0.3, y + 0.3, colors="black", linewidth=1.5)
        ax.set_title(INTERVAL_METRICS[metric], fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].set_yticks(np.arange(len(labels))[::-1].astype(float), labels, fontsize=8)
    fig.suptitle(caption, fontsize=9)
    fig.tight_layout()
    return fig


def profile_figure(taus: np.ndarray, profiles: dict[str, np.ndarray], bands: dict[str, np.ndarray], caption: str):
    """Performance profiles: the fraction of runs whose gated score exceeds τ, per algorithm, with
    its bootstrap band."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, lb in enumerate(sorted(profiles)):
        colour = plt.get_cmap("tab10")(i % 10)
        ax.plot(taus, profiles[lb], color=colour, linewidth=1.5, label=lb)
        ax.fill_between(taus, bands[lb][0], bands[lb][1], color=colour, alpha=0.2, linewidth=0)
    ax.set_xlabel("safety-gated normalized reward τ")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(caption, fontsize=9)
    fig.tight_layout()
    return fig


def rliable_figures(records: list[dict], reps: int, seed: int, agg: dict | None = None):
    """(file stem, caption, figure) of the interval figure and the performance profiles, from the
    score matrices the aggregates use; ``agg``: ``stats.aggregates``' output where the caller
    already has it (the page's table), so the figure shows exactly the table's numbers."""
    from o3bench.leaderboard import stats

    m = stats.score_matrices(records)
    if not m.cells:
        return
    agg = agg if agg is not None else stats.aggregates(m, reps, seed)
    where = (f"{len(m.cells)} (task, limit) cell(s)\n95 % stratified-bootstrap intervals ({reps} resamples, "
             f"seed {seed}; rliable)")
    yield ("aggregate-intervals", f"Aggregates of {stats.SCORE} and the safety rate",
           interval_figure(interval_data(agg), f"Aggregates over {where}"))
    taus, profiles, bands = stats.performance_profiles(m, reps, seed)
    yield ("performance-profiles", "Performance profiles of the safety-gated score",
           profile_figure(taus, profiles, bands, f"Performance profiles over {where}"))


def figures(records: list[dict], out_dir: str | Path, bootstrap: dict | None = None,
            curve_pngs: list[tuple[str, str, bytes]] | None = None) -> list[Path]:
    """Every figure of ``--format all`` / ``png``: the learning curves (PNG) and, with the
    aggregates, the interval figure and the performance profiles (PNG and SVG). ``curve_pngs``:
    ``learning_curve_pngs`` of the records' own (non-external) records, where already drawn."""
    own = [r for r in records if not r.get("external")]
    Path(out_dir).mkdir(parents=True, exist_ok=True)  # written even where no figure is due
    written = learning_curves(own, out_dir, curve_pngs)
    if bootstrap:
        for stem, _, fig in rliable_figures(own, bootstrap["reps"], bootstrap["seed"]):
            written += _save_png_and_svg(fig, Path(out_dir) / stem)
    return written
