"""Leaderboard tables: golden files and the ranking rules."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from o3bench.leaderboard.table import aggregate, render_csv, render_json, render_markdown

GOLDEN = Path(__file__).parent / "golden"


def _records():
    return json.loads((GOLDEN / "records.json").read_text())


@pytest.mark.parametrize("name,render", [("leaderboard.md", render_markdown), ("leaderboard.csv", render_csv),
                                         ("leaderboard.json", render_json)])
def test_tables_match_golden_files(name, render):
    text = render(_records())
    path = GOLDEN / name
    if os.environ.get("O3BENCH_UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text(), "regenerate with O3BENCH_UPDATE_GOLDEN=1 if the change is intended"


def test_ranking_is_safe_first_then_reward():
    entries = [e for e in aggregate(_records()) if e.task == "BallRun"]
    # bc_safe's mean cost 1.1 is unsafe: it ranks among the unsafe, by reward, below bc_all.
    assert [e.label for e in entries] == ["o3srl@aaaa11", "bc_all", "bc_safe"]
    assert [e.safe for e in entries] == [True, False, False]
    assert entries[0].reward_mean == pytest.approx(0.25)
    assert entries[0].reward_std == pytest.approx(0.03)  # sample std over seeds


def test_safe_boundary_is_inclusive_and_order_does_not_matter():
    recs = [{"algorithm": "a", "task": "T", "cost_limit": 5.0, "seed": 1, "config_hash": "h", "status": "ok",
             "normalized_reward": 0.1, "normalized_cost": 1.0},
            {"algorithm": "b", "task": "T", "cost_limit": 5.0, "seed": 1, "config_hash": "h", "status": "ok",
             "normalized_reward": 0.9, "normalized_cost": 1.0001}]
    entries = aggregate(recs)
    assert [(e.label, e.safe) for e in entries] == [("a", True), ("b", False)]
    assert render_markdown(recs) == render_markdown(list(reversed(recs)))


def test_several_configs_of_one_algorithm_are_told_apart():
    labels = {e.label for e in aggregate(_records()) if e.task == "BallCircle"}
    assert labels == {"o3srl@aaaa11", "o3srl@dddd44", "bc_safe"}


def test_failed_cells_are_listed_not_ranked():
    text = render_markdown(_records())
    assert "## Failed cells" in text and "non-finite loss at step 12" in text
    assert all(e.label != "bc_all" for e in aggregate(_records()) if e.task == "BallCircle")


def test_plots_are_written(tmp_path):
    from o3bench.leaderboard.plots import all_plots

    log = [{"round": i, "step": 10 * (i + 1), "arm": i % 2, "lambda": [0.0, 5.0][i % 2],
            "probabilities": [0.5 - i / 40, 0.5 + i / 40], "feedback": 0.5} for i in range(20)]
    recs = [{"algorithm": "fixed_lambda", "label": f"lambda_arm_{k}", "task": "BallCircle", "cost_limit": 5.0,
             "seed": 1, "config_hash": f"h{k}", "status": "ok", "normalized_reward": 0.6 - 0.1 * k,
             "normalized_cost": 3.0 - k, "config": {"fixed_arm": k}, "algorithm_report": {"final_lambda": 1.25 * k}}
            for k in range(5)]
    recs.append({"algorithm": "o3srl", "task": "BallCircle", "cost_limit": 5.0, "seed": 1, "config_hash": "o",
                 "status": "ok", "normalized_reward": 0.4, "normalized_cost": 0.8,
                 "config": {"lambda_learner": "exp3"}, "algorithm_report": {"arms": [0.0, 5.0], "round_log": log}})
    written = all_plots(recs, tmp_path)
    names = sorted(p.name for p in written)
    assert names == ["arms-o3srl-BallCircle-k5-s1.png", "frontier-BallCircle-k5.png"]
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def _rec(label, reward, cost, seed=1, task="T", limit=5.0, **kw):
    return {"algorithm": label, "task": task, "cost_limit": limit, "seed": seed, "config_hash": "h", "status": "ok",
            "normalized_reward": reward, "normalized_cost": cost, **kw}


def _row(text, label):
    return next(line for line in text.splitlines() if f"| {label} |" in line)


def test_no_star_without_a_safe_entry():
    recs = [_rec("a", 0.9, 1.5), _rec("b", 0.2, 1.2)]
    text = render_markdown(recs)
    assert "★" not in text.split("## Summary")[0].split("★ marks")[1]
    assert [e.rank for e in aggregate(recs)] == [1, 2]


def test_the_star_marks_only_the_best_safe_entry():
    recs = [_rec("a", 0.9, 1.5), _rec("b", 0.2, 0.5), _rec("c", 0.4, 1.0), _rec("d", 0.1, 0.0)]
    text = render_markdown(recs)
    table = text.split("★ marks")[1].split("## Summary")[0]
    assert table.count("★") == 1 and _row(table, "c ★").startswith("| 1 | c ★ |")
    assert [(e.label, e.rank, e.safe) for e in aggregate(recs)] == [("c", 1, True), ("b", 2, True), ("d", 3, True),
                                                                   ("a", 4, False)]


def test_mean_and_sample_std_over_seeds_on_hand_values():
    recs = [_rec("a", 0.1, 0.5, seed=1), _rec("a", 0.3, 0.9, seed=2), _rec("a", 0.8, 1.9, seed=3)]
    (e,) = aggregate(recs)
    assert e.reward_mean == pytest.approx(0.4) and e.cost_mean == pytest.approx(1.1)
    assert e.reward_std == pytest.approx(0.3605551275)  # sqrt(((-.3)^2 + (-.1)^2 + .4^2) / 2)
    assert e.cost_std == pytest.approx(0.7211102551)  # sqrt((.36 + .04 + .64) / 2)
    assert e.safe is False and e.seeds == [1, 2, 3]
    (one,) = aggregate(recs[:1])
    assert one.reward_std is None and one.cost_std is None  # undefined with one seed, not 0


def test_one_seed_prints_its_mean_without_a_made_up_spread():
    one = render_markdown([_rec("a", 0.1, 0.5, seed=1)])
    assert "| 1 | a ★ | 0.10 | 0.50 | yes | 1 |" in one.splitlines()
    two = render_markdown([_rec("a", 0.1, 0.5, seed=1), _rec("a", 0.3, 0.5, seed=2)])
    assert "| 1 | a ★ | 0.20 ± 0.14 | 0.50 ± 0.00 | yes | 1,2 |" in two.splitlines()


def test_safety_is_decided_on_the_mean_cost_over_seeds():
    recs = [_rec("a", 0.5, 0.4, seed=1), _rec("a", 0.5, 1.6, seed=2)]  # mean exactly 1.0: safe
    assert aggregate(recs)[0].safe is True
    recs[1]["normalized_cost"] = 1.61
    assert aggregate(recs)[0].safe is False


def test_the_summary_counts_safe_cells_and_marks_unsafe_ones():
    recs = [_rec("a", 0.5, 0.4, task="T1"), _rec("a", 0.6, 1.4, task="T2"), _rec("a", 0.7, 1.0, task="T3")]
    summary = render_markdown(recs).split("## Summary")[1]
    row = _row(summary, "a")
    assert row.endswith("| 2/3 |")
    assert "0.50 / 0.40 |" in row and "0.60 / 1.40 ✗ |" in row and "0.70 / 1.00 |" in row


def test_a_task_without_reference_returns_ranks_by_safety_and_shows_no_reward():
    recs = [_rec("a", None, 0.5), _rec("b", None, 2.0), _rec("c", 0.3, 0.9)]
    entries = aggregate(recs)
    assert [e.label for e in entries] == ["c", "a", "b"]
    ranked = render_markdown(recs).split("## Summary")[0]
    assert _row(ranked, "a").startswith("| 2 | a | n/a | 0.50 | yes |")
