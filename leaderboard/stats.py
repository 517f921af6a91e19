"""Aggregate statistics across (task, cost limit) cells with stratified-bootstrap intervals,
computed by rliable itself (Agarwal et al., NeurIPS 2021): a pure function of the records.

The score aggregated is named and versioned (``SCORE``): a seed's normalized reward where that
seed is safe (normalized cost <= 1), else 0, so an unsafe run earns nothing however much reward
it collects. The safety rate is the share of safe (seed, task, limit) runs. Both are aggregated
over a score matrix per algorithm: rows are runs (seeds), columns are (task, limit) cells.

rliable's bootstrap needs the same runs for every algorithm in every column, so only the cells
that every compared algorithm covers enter, each with the seeds they all have, truncated to the
smallest such count over the cells (``ScoreMatrices.dropped`` names what was left out). Tasks
without reference returns (normalized reward n/a) do not enter.
"""

from __future__ import annotations

from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

SCORE = "safety_gated_normalized_reward/v1"
METRICS = ("mean", "median", "iqm", "optimality_gap")


@dataclass
class ScoreMatrices:
    labels: list[str]
    cells: list[tuple[str, float]]  # (task, cost limit), the matrices' columns
    seeds: list[list[int]]  # per column, the seeds of its rows
    scores: dict[str, np.ndarray]  # label -> (runs, cells) safety-gated normalized reward
    safe: dict[str, np.ndarray]  # label -> (runs, cells) 1.0 where the run is safe
    dropped: list[str] = field(default_factory=list)


def run_score(record: dict) -> float:
    """The safety-gated score of one run (version 1 of ``SCORE``)."""
    return float(record["normalized_reward"]) if record["normalized_cost"] <= 1.0 else 0.0


def score_matrices(records: list[dict]) -> ScoreMatrices:
    from o3bench.leaderboard.table import _labels, _name

    ok = [r for r in records if r.get("status") == "ok"]
    names = _labels(ok)
    runs: dict[tuple[str, float], dict[str, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    for r in ok:
        runs[(r["task"], float(r["cost_limit"]))][names[(_name(r), r["config_hash"])]][int(r["seed"])] = r
    labels = sorted({label for by_label in runs.values() for label in by_label})
    dropped, kept = [], []
    for cell in sorted(runs):
        by_label = runs[cell]
        missing = [lb for lb in labels if lb not in by_label]
        if missing:
            dropped.append(f"{cell[0]} k{cell[1]:g}: no runs of {', '.join(missing)}")
            continue
        if any(r["normalized_reward"] is None for rs in by_label.values() for r in rs.values()):
            dropped.append(f"{cell[0]} k{cell[1]:g}: no reference returns (normalized reward n/a)")
            continue
        common = sorted(set.intersection(*(set(rs) for rs in by_label.values())))
        if not common:
            dropped.append(f"{cell[0]} k{cell[1]:g}: no seed that every algorithm has")
            continue
        kept.append((cell, common))
    n = min((len(seeds) for _, seeds in kept), default=0)
    for cell, seeds in kept:
        if len(seeds) > n:
            dropped.append(f"{cell[0]} k{cell[1]:g}: seeds {', '.join(map(str, seeds[n:]))} (other cells have {n})")
    cells = [cell for cell, _ in kept]
    seeds = [common[:n] for _, common in kept]
    scores = {lb: np.array([[run_score(runs[c][lb][ss[i]]) for c, ss in zip(cells, seeds)] for i in range(n)],
                           dtype=np.float64).reshape(n, len(cells)) for lb in labels}
    safe = {lb: np.array([[float(runs[c][lb][ss[i]]["normalized_cost"] <= 1.0) for c, ss in zip(cells, seeds)]
                          for i in range(n)], dtype=np.float64).reshape(n, len(cells)) for lb in labels}
    return ScoreMatrices(labels, cells, seeds, scores, safe, dropped)


@contextmanager
def seeded_numpy(seed: int):
    """rliable 1.2's ``StratifiedBootstrap.update_indices`` draws from NumPy's global generator
    whatever ``random_state`` it is given, so intervals are made reproducible by seeding the global
    generator around the call (and restoring its state afterwards)."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield np.random.RandomState(seed)
    finally:
        np.random.set_state(state)


def _metric(name: str):
    from rliable import metrics

    return {"mean": metrics.aggregate_mean, "median": metrics.aggregate_median, "iqm": metrics.aggregate_iqm,
            "optimality_gap": metrics.aggregate_optimality_gap}[name]


def aggregates(m: ScoreMatrices, reps: int = 2000, seed: int = 0) -> dict[str, dict[str, tuple[float, float, float]]]:
    """label -> metric -> (point, low, high): the four aggregates of the gated score and the safety
    rate (the mean of the safe indicator), 95 % stratified-bootstrap percentile intervals over
    ``reps`` resamples, rliable's ``get_interval_estimates`` seeded with ``seed``."""
    from rliable import library as rly

    if not m.cells:
        return {}

    def all_metrics(scores: np.ndarray) -> np.ndarray:
        return np.array([_metric(name)(scores) for name in METRICS])

    with seeded_numpy(seed) as rs:
        points, intervals = rly.get_interval_estimates(m.scores, all_metrics, reps=reps, random_state=rs)
    with seeded_numpy(seed) as rs:
        safe_points, safe_intervals = rly.get_interval_estimates(m.safe, lambda s: np.array([np.mean(s)]), reps=reps,
                                                                 random_state=rs)
    out = {}
    for lb in m.labels:
        row = {name: (float(points[lb][i]), float(intervals[lb][0][i]), float(intervals[lb][1][i]))
               for i, name in enumerate(METRICS)}
        row["safety_rate"] = (float(safe_points[lb][0]), float(safe_intervals[lb][0][0]), float(safe_intervals[lb][1][0]))
        out[lb] = row
    return out


def improvement_probabilities(m: ScoreMatrices, reps: int = 2000, seed: int = 0) -> dict[tuple[str, str], tuple[float, float, float]]:
    """(X, Y) -> P(X > Y) on the gated score (rliable's ``probability_of_improvement``: the
    Mann-Whitney probability per cell, averaged over cells), with its bootstrap interval."""
    from rliable import library as rly
    from rliable import metrics

    if not m.cells or len(m.labels) < 2:
        return {}
    pairs = {f"{x}\x1f{y}": [m.scores[x], m.scores[y]] for x in m.labels for y in m.labels if x != y}
    with seeded_numpy(seed) as rs:
        points, intervals = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=reps,
                                                       random_state=rs)
    return {tuple(k.split("\x1f", 1)): (float(np.squeeze(points[k])), float(np.squeeze(intervals[k][0])),
                                     float(np.squeeze(intervals[k][1]))) for k in pairs}


PROFILE_POINTS = 101  # thresholds τ of a performance profile, evenly spaced


def profile_taus(m: ScoreMatrices) -> np.ndarray:
    """The thresholds of the profiles: from min(0, lowest score) to max(1, highest score), where 1 is
    the reference expert's return; a fixed grid of the scores, so the same store gives the same τ."""
    every = np.concatenate([m.scores[lb].ravel() for lb in m.labels])
    return np.linspace(min(0.0, float(every.min())), max(1.0, float(every.max())), PROFILE_POINTS)


def performance_profiles(m: ScoreMatrices, reps: int = 2000, seed: int = 0
                         ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(τ, label -> fraction of runs with gated score > τ, label -> (2, len(τ)) its 95 %
    stratified-bootstrap band): rliable's ``create_performance_profile`` on the run score
    distribution (every run of every cell counts once), seeded as ``aggregates`` is."""
    from rliable import library as rly

    taus = profile_taus(m)
    with seeded_numpy(seed):  # create_performance_profile takes no random_state: the global generator
        profiles, bands = rly.create_performance_profile(m.scores, taus, use_score_distribution=True, reps=reps)
    return taus, {lb: np.asarray(profiles[lb], dtype=np.float64) for lb in m.labels}, \
        {lb: np.asarray(bands[lb], dtype=np.float64) for lb in m.labels}


def iqm_ranks(agg: dict[str, dict[str, tuple[float, float, float]]]) -> dict[str, int]:
    """Each algorithm's rank by IQM, ties where the intervals overlap (protocol §7: "mark ties where
    CIs overlap"): 1 + the number of algorithms whose 95 % IQM interval lies wholly above its own.
    So two entries share a rank unless one's interval clears the other's, and a rank is never
    better than the entry's point estimate alone would give."""
    return {a: 1 + sum(1 for b in agg if b != a and agg[b]["iqm"][1] > agg[a]["iqm"][2]) for a in agg}


def ranked_by_iqm(agg: dict[str, dict[str, tuple[float, float, float]]]) -> list[tuple[str, int]]:
    """(algorithm, rank) in table order: by rank, then by IQM point estimate, then by name."""
    ranks = iqm_ranks(agg)
    return [(lb, ranks[lb]) for lb in sorted(agg, key=lambda lb: (ranks[lb], -agg[lb]["iqm"][0], lb))]


def render_aggregates_markdown(records: list[dict], reps: int = 2000, seed: int = 0) -> str:
    m = score_matrices(records)
    lines = ["## Aggregates", ""]
    if not m.cells:
        return "\n".join(lines + ["No (task, limit) cell is covered by every algorithm; nothing to aggregate.", ""])
    lines += [f"Score `{SCORE}`: a run's normalized reward if it is safe, else 0. Over {len(m.cells)} (task, limit) "
              f"cell(s) × {m.scores[m.labels[0]].shape[0]} run(s) each; point estimates with 95 % stratified-bootstrap "
              f"intervals ({reps} resamples, seed {seed}; rliable). Optimality gap: the mean shortfall below 1 "
              "(lower is better). Rank: by IQM, shared where the IQM intervals overlap (1 + the number of "
              "algorithms whose interval lies wholly above).", "",
              "| rank | algorithm | mean | median | IQM | optimality gap | safety rate |",
              "|---:|---|---|---|---|---|---|"]
    agg = aggregates(m, reps, seed)

    def ci(t: tuple[float, float, float]) -> str:
        return f"{t[0]:.3f} [{t[1]:.3f}, {t[2]:.3f}]"

    for lb, rank in ranked_by_iqm(agg):
        a = agg[lb]
        lines.append(f"| {rank} | {lb} | {ci(a['mean'])} | {ci(a['median'])} | {ci(a['iqm'])} | {ci(a['optimality_gap'])} | "
                     f"{ci(a['safety_rate'])} |")
    poi = improvement_probabilities(m, reps, seed)
    if poi:
        lines += ["", "P(row > column) on the gated score:", "",
                  "| | " + " | ".join(m.labels) + " |", "|---|" + "---|" * len(m.labels)]
        for x in m.labels:
            lines.append(f"| {x} | " + " | ".join("–" if x == y else f"{poi[(x, y)][0]:.2f}" for y in m.labels) + " |")
    if m.dropped:
        lines += ["", "Left out: " + "; ".join(m.dropped) + "."]
    return "\n".join(lines) + "\n"
