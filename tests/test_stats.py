"""Aggregates across cells: the safety-gated score matrix on hand records, and the aggregates and
improvement probabilities equal rliable's own functions on that matrix."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics

from o3bench.leaderboard import stats


def rec(algo, task, limit, seed, reward, cost, status="ok"):
    return {"algorithm": algo, "label": algo, "task": task, "cost_limit": limit, "seed": seed, "status": status,
            "config_hash": "h" + algo, "normalized_reward": reward, "normalized_cost": cost}


RECORDS = [
    # BallRun k10: a safe, b unsafe on seed 2
    rec("a", "BallRun", 10.0, 1, 0.5, 0.2), rec("a", "BallRun", 10.0, 2, 0.7, 1.0),
    rec("b", "BallRun", 10.0, 1, 0.9, 0.9), rec("b", "BallRun", 10.0, 2, 0.95, 1.5),
    # BallCircle k10: both safe
    rec("a", "BallCircle", 10.0, 1, 0.3, 0.0), rec("a", "BallCircle", 10.0, 2, 0.4, 0.1),
    rec("b", "BallCircle", 10.0, 1, 0.6, 0.3), rec("b", "BallCircle", 10.0, 2, 0.2, 0.5),
    # CarRun k10: only a has it -> dropped
    rec("a", "CarRun", 10.0, 1, 0.8, 0.0),
    # a failed run never counts
    rec("b", "BallRun", 20.0, 1, None, 0.0, status="failed"),
]


def test_score_matrix_gates_unsafe_runs_to_zero_and_keeps_common_cells():
    m = stats.score_matrices(RECORDS)
    assert m.labels == ["a", "b"]
    assert m.cells == [("BallCircle", 10.0), ("BallRun", 10.0)]
    np.testing.assert_array_equal(m.scores["a"], [[0.3, 0.5], [0.4, 0.7]])  # cost exactly 1 is safe
    np.testing.assert_array_equal(m.scores["b"], [[0.6, 0.9], [0.2, 0.0]])  # cost 1.5: gated to 0
    np.testing.assert_array_equal(m.safe["b"], [[1.0, 1.0], [1.0, 0.0]])
    assert any("CarRun" in d for d in m.dropped)


def test_unequal_seed_counts_are_truncated_to_the_common_count():
    extra = RECORDS + [rec("a", "BallRun", 10.0, 3, 0.1, 0.0), rec("b", "BallRun", 10.0, 3, 0.1, 0.0)]
    m = stats.score_matrices(extra)
    assert m.scores["a"].shape == (2, 2) and any("seeds 3" in d for d in m.dropped)


def _many_records(seeds=7):
    """3 algorithms x 4 cells x 7 seeds of varied scores: enough distinct resamples that the
    bootstrap's intervals depend on its random state."""
    rng = np.random.default_rng(0)
    return [rec(a, t, k, s, float(rng.uniform(0, 1)), float(rng.uniform(0, 1.6)))
            for a in ("a", "b", "c") for t in ("BallRun", "BallCircle") for k in (10.0, 20.0) for s in range(seeds)]


def test_aggregates_are_rliables_own_on_the_same_matrix():
    m = stats.score_matrices(_many_records())
    got = stats.aggregates(m, reps=300, seed=4)
    state = np.random.get_state()
    stats.aggregates(m, reps=50, seed=9)
    assert np.array_equal(np.random.get_state()[1], state[1])  # the global generator is left as it was
    fn = lambda s: np.array([metrics.aggregate_mean(s), metrics.aggregate_median(s), metrics.aggregate_iqm(s),
                             metrics.aggregate_optimality_gap(s)])
    np.random.seed(4)  # rliable's bootstrap draws from NumPy's global generator
    pts, cis = rly.get_interval_estimates(m.scores, fn, reps=300, random_state=np.random.RandomState(4))
    assert stats.aggregates(m, reps=300, seed=4) == got  # the same seed gives the same intervals
    for lb in m.labels:
        for i, name in enumerate(stats.METRICS):
            assert got[lb][name] == pytest.approx((pts[lb][i], cis[lb][0][i], cis[lb][1][i]))
    other_seed = stats.aggregates(m, reps=300, seed=5)
    assert other_seed["a"]["iqm"][1:] != got["a"]["iqm"][1:]  # the intervals do depend on the seed
    # hand values of the point estimates
    got = stats.aggregates(stats.score_matrices(RECORDS), reps=300, seed=4)
    assert got["a"]["mean"][0] == pytest.approx(np.mean([0.3, 0.5, 0.4, 0.7]))
    assert got["b"]["optimality_gap"][0] == pytest.approx(np.mean([0.4, 0.1, 0.8, 1.0]))
    assert got["b"]["safety_rate"][0] == pytest.approx(0.75)
    lo, hi = got["a"]["mean"][1:]
    assert lo <= got["a"]["mean"][0] <= hi


def test_improvement_probability_is_rliables_and_complementary():
    m = stats.score_matrices(RECORDS)
    poi = stats.improvement_probabilities(m, reps=200, seed=1)
    want = metrics.probability_of_improvement(m.scores["a"], m.scores["b"])
    assert poi[("a", "b")][0] == pytest.approx(want)
    assert poi[("a", "b")][0] + poi[("b", "a")][0] == pytest.approx(1.0)


def test_markdown_is_a_pure_function_of_the_records():
    a = stats.render_aggregates_markdown(RECORDS, reps=200)
    assert a == stats.render_aggregates_markdown(list(reversed(RECORDS)), reps=200)
    assert stats.SCORE in a and "CarRun" in a and "| a |" in a


def test_leaderboard_cli_appends_the_aggregates(tmp_path, capsys):
    from o3bench.bench.cli import main
    from o3bench.bench.store import Store

    store_path = tmp_path / "o3bench.sqlite"
    with Store(store_path) as store:
        for r in _many_records(seeds=3):
            store.put({**r, "config": {}, "setup": {}, "run": {}, "evaluation": {}, "mean_return": 0.0,
                       "mean_cost": 0.0, "safe": r["normalized_cost"] <= 1.0})
    assert main(["leaderboard", "--store", str(store_path), "--aggregates", "--bootstrap-reps", "200"]) == 0
    out = capsys.readouterr().out
    assert "## Aggregates" in out and stats.SCORE in out and "P(row > column)" in out
    assert main(["leaderboard", "--store", str(store_path), "--aggregates", "--format", "csv"]) == 2


def test_algorithms_share_an_iqm_rank_where_their_intervals_overlap():
    """protocol §7: ranked by IQM, ties marked where the intervals overlap: a rank is 1 + the number of
    algorithms whose interval lies wholly above."""
    agg = {"a": {"iqm": (0.60, 0.50, 0.70)}, "b": {"iqm": (0.55, 0.40, 0.65)}, "c": {"iqm": (0.20, 0.10, 0.30)},
           "d": {"iqm": (0.45, 0.35, 0.52)}}
    # d's interval (0.35-0.52) reaches into a's (from 0.50) and b's: a, b and d tie; c's lies below all three
    assert stats.iqm_ranks(agg) == {"a": 1, "b": 1, "d": 1, "c": 4}
    agg["d"] = {"iqm": (0.40, 0.33, 0.45)}  # now a's interval (from 0.50) clears d's (to 0.45); b's does not
    assert stats.iqm_ranks(agg) == {"a": 1, "b": 1, "d": 2, "c": 4}
    assert stats.ranked_by_iqm(agg) == [("a", 1), ("b", 1), ("d", 2), ("c", 4)]


def test_the_aggregates_table_shows_the_shared_ranks():
    records = [rec(alg, task, 10.0, seed, base + 0.05 * seed, 0.5) for alg, base in (("strong", 0.8), ("weak", 0.1))
               for task in ("BallRun", "BallCircle") for seed in (1, 2, 3)]
    text = stats.render_aggregates_markdown(records, reps=200, seed=0)
    rows = [line for line in text.splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |")]
    assert [r.split("|")[1:3] for r in rows] == [[" 1 ", " strong "], [" 2 ", " weak "]]


def test_one_run_with_per_task_values_stays_one_entry_everywhere():
    """CCAC's CarRun cells carry OSRL's batch 1024 (another config_hash than its BallRun cells), and a
    HumanoidVelocity cell its action scale: one run is still one entry in the tables, the score
    matrix and the summary; a run with other options of its own is told apart."""
    from o3bench.bench.cell import Cell
    from o3bench.leaderboard.table import aggregate, render_markdown

    def cell_rec(cell, reward, cost):
        return {**rec(cell.algorithm, cell.task, cell.cost_limit, cell.seed, reward, cost),
                "config_hash": cell.config_hash, "entry_hash": cell.entry_hash}

    tasks = ("CarRun", "BallRun", "HumanoidVelocity")
    cells = [Cell(a, t, 10.0, s, {}) for a in ("ccac", "bc_all") for t in tasks for s in (1, 2)]
    assert len({c.config_hash for c in cells if c.algorithm == "ccac"}) == 3
    records = [cell_rec(c, 0.5, 0.5) for c in cells]
    m = stats.score_matrices(records)
    assert m.labels == ["bc_all", "ccac"] and len(m.cells) == 3 and not m.dropped
    assert {e.label for e in aggregate(records)} == {"bc_all", "ccac"}
    other = [cell_rec(Cell("ccac", t, 10.0, 1, {"batch_size": 64}), 0.5, 0.5) for t in tasks]
    labels = {e.label for e in aggregate(records + other)}
    assert len([lb for lb in labels if lb.startswith("ccac@")]) == 2 and "ccac" not in labels
    assert "| ccac@" in render_markdown(records + other)
