"""The field's layouts (DSRL, O3SRL, summary), LaTeX, the provenance footer, and golden files of
every format and layout rendered from a small store built here."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import pytest

from o3bench.leaderboard import layouts
from o3bench.leaderboard.render import EXTENSIONS, latex_escape, render

GOLDEN = Path(__file__).parent / "golden"
DATASETS = {"BallRun": "11" * 32, "BallCircle": "22" * 32}


def rec(algo, task, limit, seed, reward, cost, status="ok", revision="abc123", **kw):
    r = {"algorithm": algo, "label": algo, "task": task, "cost_limit": limit, "seed": seed, "config_hash": "h" + algo,
         "status": status, "suite": "tiny", "normalized_reward": reward, "normalized_cost": cost,
         "mean_cost": None if cost is None else cost * limit,
         "provenance": {"packages": {"o3bench": "0.1.0"}, "git": {"revision": revision, "dirty": False}},
         "setup": {"dataset": "quick", "dataset_seed": 0, "episodes": 20},
         "evaluation": {"episodes": 20},
         "dataset": {"source": "quick", "content_sha256": DATASETS[task]}}
    if status == "failed":
        r["failure"] = "non-finite loss"
    return {**r, **kw}


def store_records():
    """Two tasks at κ 5 and 10, three algorithms, two seeds; 'partial' ran BallRun at κ 5 only; a
    failed cell."""
    rs = []
    table = {  # (algo, task): (reward at 5, cost at 5, reward at 10, cost at 10), seed 2 adds 0.1 to each
        ("o3srl", "BallRun"): (0.2, 0.1, 0.3, 0.5), ("o3srl", "BallCircle"): (0.5, 0.2, 0.6, 0.8),
        ("bc_all", "BallRun"): (0.6, 3.0, 0.7, 1.5), ("bc_all", "BallCircle"): (0.8, 2.0, 0.8, 1.1),
        ("bc_safe", "BallRun"): (0.25, 0.9, 0.35, 0.7), ("bc_safe", "BallCircle"): (0.3, 0.0, 0.4, 0.2),
    }
    for (algo, task), (r5, c5, r10, c10) in table.items():
        for seed, d in ((1, 0.0), (2, 0.1)):
            rs.append(rec(algo, task, 5.0, seed, r5 + d, c5 + d))
            rs.append(rec(algo, task, 10.0, seed, r10 + d, c10 + d, revision="def456"))
    rs.append(rec("partial", "BallRun", 5.0, 1, 0.9, 0.1))
    rs.append(rec("bc_all", "BallRun", 20.0, 1, None, None, status="failed"))
    return rs


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    from o3bench.bench.store import Store

    path = tmp_path_factory.mktemp("store") / "results.sqlite"
    with Store(path) as s:
        for r in store_records():
            s.put(r)
        return s.records(status=None)


CASES = [(layout, fmt) for layout in layouts.LAYOUTS for fmt in ("md", "csv", "latex", "json")]


@pytest.mark.parametrize("layout,fmt", CASES, ids=[f"{lay}-{f}" for lay, f in CASES])
def test_every_layout_and_format_matches_its_golden_file(stored, layout, fmt):
    text = render(stored, fmt, layout, published=(layout == "o3srl"))
    path = GOLDEN / f"store-{layout}.{EXTENSIONS[fmt]}"
    if os.environ.get("O3BENCH_UPDATE_GOLDEN"):
        path.write_text(text)
    assert text == path.read_text(), "regenerate with O3BENCH_UPDATE_GOLDEN=1 if the change is intended"


def test_outputs_are_a_pure_function_of_the_records(stored, monkeypatch):
    """Same records in any order give the same bytes, and rendering never asks git or the clock."""
    import subprocess
    import time

    first = {(lay, f): render(stored, f, lay) for lay in layouts.LAYOUTS for f in ("md", "csv", "latex", "json")}

    def refuse(*a, **k):
        raise AssertionError("the leaderboard must not run commands or read the clock")

    monkeypatch.setattr(subprocess, "run", refuse)
    monkeypatch.setattr(time, "time", refuse)
    shuffled = list(stored)
    random.Random(3).shuffle(shuffled)
    again = {(lay, f): render(shuffled, f, lay) for lay in layouts.LAYOUTS for f in ("md", "csv", "latex", "json")}
    assert again == first


def test_dsrl_layout_averages_each_seed_over_the_limits_then_over_seeds(stored):
    by = {(a.task, a.label): a for a in layouts.task_averages(stored)}
    a = by[("BallRun", "o3srl")]
    # seed 1: (0.2 + 0.3) / 2 = 0.25, seed 2: 0.35; mean 0.30, sample std 0.0707
    assert a.limits == [5.0, 10.0] and a.seeds == [1, 2]
    assert a.reward_mean == pytest.approx(0.30) and a.reward_std == pytest.approx(0.0707107, abs=1e-6)
    assert a.cost_mean == pytest.approx(0.35) and a.safe and a.complete
    bc = by[("BallRun", "bc_all")]
    assert bc.cost_mean == pytest.approx(2.3) and not bc.safe


def test_dsrl_best_safe_is_the_highest_safe_complete_entry_per_task(stored):
    avgs = layouts.task_averages(stored)
    best = sorted((a.task, a.label) for a in avgs if a.best)
    # BallRun: partial (0.9, safe) ran κ 5 only, so it cannot be best; bc_safe 0.35 > o3srl 0.30.
    assert best == [("BallCircle", "o3srl"), ("BallRun", "bc_safe")]
    partial = next(a for a in avgs if a.label == "partial")
    assert partial.safe and not partial.complete and not partial.best
    row = next(r for r in layouts.dsrl_table(stored).rows if r[0].text == "BallRun")
    assert [c.style for c in row[2:]] == ["unsafe", "best", "safe", "safe"]  # bc_all, bc_safe, o3srl, partial
    assert row[5].text.endswith("†")


def test_o3srl_layout_shows_one_kappa_and_marks_the_best_safe(stored):
    t = layouts.o3srl_table(stored, kappa=10.0)
    assert t.title.startswith("Cost limit κ = 10")
    assert "partial reward" not in t.header  # partial has no κ = 10 run
    row = next(r for r in t.rows if r[0].text == "BallRun")
    header = t.header
    reward = {h.removesuffix(" reward"): row[i] for i, h in enumerate(header) if h.endswith(" reward")}
    assert reward["o3srl"].text == "0.35 ± 0.07" and reward["o3srl"].style == "safe"
    assert reward["bc_safe"].text == "0.40 ± 0.07 ★" and reward["bc_safe"].style == "best"
    assert reward["bc_all"].style == "unsafe"


def test_budget_layout_reports_the_episode_cost_in_cost_units(stored):
    """Per κ the mean episode cost itself (normalized × κ in this store: bc_all on BallCircle spends
    10 and 10.5 at κ = 5), safety and the star from the normalized cost; published costs times κ."""
    t = layouts.budget_table(stored)
    assert t.header == ["task", "algorithm", "κ=5 reward", "κ=5 cost", "κ=10 reward", "κ=10 cost"]
    row = {(r[0].text, r[1].text): r[2:] for r in t.rows}
    assert row[("BallCircle", "bc_all")][1].text == "10.25 ± 0.35" and row[("BallCircle", "bc_all")][1].style == "unsafe"
    assert row[("BallRun", "bc_safe")][3].text == "7.50 ± 0.71" and row[("BallRun", "bc_safe")][2].style == "best"
    assert [c.text for c in row[("BallRun", "partial")]] == ["0.90 ★", "0.50", "–", "–"]
    over = [dict(r, normalized_cost=2.0) if r["task"] == "BallRun" and r["cost_limit"] == 5.0 else r for r in stored]
    assert not any(b.best for b in layouts.budget_entries(over) if (b.task, b.cost_limit) == ("BallRun", 5.0))
    spent = [dict(r, mean_cost=r["mean_cost"] + 1.0) if r.get("mean_cost") is not None else r for r in stored]
    assert {(b.task, b.label, b.cost_limit): b.episode_cost_mean for b in layouts.budget_entries(spent)}[
        ("BallRun", "partial", 5.0)] == pytest.approx(1.5)  # read from the records' mean_cost, not rebuilt
    circle = [rec("o3srl", "BallCircle", k, 1, 0.3, 0.2) for k in (20.0, 40.0)]
    from o3bench.leaderboard.published import published_rows

    pub = layouts.budget_table(circle, published_rows({"BallCircle"}))
    prow = next(r for r in pub.rows if r[1].style == "published")
    assert [c.text for c in prow[2:]] == ["0.69", "11.60", "0.76", "25.60"]


def test_summary_ranks_safe_share_first_then_gated_reward(stored):
    rows = layouts.summary_rows(stored)
    # o3srl and bc_safe are both safe on 4/4: the mean gated reward decides (0.45 against 0.375).
    assert [(s.label, s.safe_cells, s.cells) for s in rows] == [
        ("partial", 1, 1), ("o3srl", 4, 4), ("bc_safe", 4, 4), ("bc_all", 0, 4)]
    assert rows[1].gated_mean == pytest.approx(0.45) and rows[2].gated_mean == pytest.approx(0.375)
    assert rows[3].gated_mean == 0.0 and rows[3].reward_mean == pytest.approx(0.775)


def test_latex_is_booktabs_and_escapes_markup():
    recs = [rec("a_b&c%$#{}~^\\", "BallRun", 5.0, 1, 0.5, 0.2)]
    text = render(recs, "latex", "limit")
    assert r"\toprule" in text and r"\midrule" in text and r"\bottomrule" in text
    assert r"a\_b\&c\%\$\#\{\}\textasciitilde{}\textasciicircum{}\textbackslash{}" in text
    assert latex_escape("0.25 ± 0.03 ★ κ") == r"0.25 $\pm$ 0.03 $\star$ $\kappa$"
    assert latex_escape("é") == "?"


def test_footer_states_the_records_provenance(stored):
    text = render(stored, "md", "summary")
    footer = text.split("## Provenance")[1]
    assert "o3bench version(s) of the runs: 0.1.0" in footer
    assert "git revision(s) of the runs: abc123, def456" in footer
    assert "suites: tiny" in footer and "seeds: 1, 2" in footer and "episodes per seed: 20" in footer
    assert "BallCircle/quick/s0 2222222222222222" in footer and "BallRun/quick/s0 1111111111111111" in footer
    assert "records: 25 finished, 1 failed" in footer
    doc = json.loads(render(stored, "json", "dsrl"))
    assert doc["provenance"]["datasets"][1] == {"task": "BallRun", "source": "quick", "seed": 0,
                                                "content_sha256": "11" * 32}
    agg = render(stored, "md", "limit", bootstrap={"reps": 200, "seed": 7})
    assert "bootstrap: 200 resamples, seed 7" in agg.split("## Provenance")[1]
    for fmt in ("csv", "latex"):
        assert "git revision(s) of the runs: abc123, def456" in render(stored, fmt, "dsrl")


def test_a_dirty_tree_is_named_in_the_footer():
    r = rec("a", "BallRun", 5.0, 1, 0.5, 0.2)
    r["provenance"]["git"]["dirty"] = True
    assert "abc123+dirty" in render([r], "md", "limit")


def test_cli_layout_and_latex_are_the_renderers_output(tmp_path, capsys):
    from o3bench.bench.cli import main
    from o3bench.bench.store import Store

    path = tmp_path / "s.sqlite"
    with Store(path) as s:
        for r in store_records():
            s.put(r)
        records = s.records(status=None)
    for layout in layouts.LAYOUTS:
        assert main(["leaderboard", "--store", str(path), "--layout", layout, "--format", "latex"]) == 0
        assert capsys.readouterr().out == render(records, "latex", layout)
    assert main(["leaderboard", "--store", str(path), "--layout", "o3srl", "--kappa", "10", "--out",
                 str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "leaderboard.md").read_text() == render(records, "md", "o3srl", kappa=10.0)


def test_format_all_writes_every_format_of_every_layout_from_the_quick_store(tmp_path, capsys):
    import shutil

    from o3bench.bench.cli import main
    from o3bench.bench.store import Store
    from o3bench.leaderboard.render import FORMATS

    store = tmp_path / "quick.sqlite"
    shutil.copy(Path(__file__).parent.parent / "docs" / "results" / "quick.sqlite", store)
    out = tmp_path / "all"
    assert main(["leaderboard", "--store", str(store), "--format", "all", "--out", str(out), "--published"]) == 0
    expected = {f"leaderboard-{lay}.{EXTENSIONS[f]}" for lay in layouts.LAYOUTS for f in FORMATS if f != "html"}
    with Store(store) as s:
        records = s.records(status=None)
    # every (task, algorithm) whose records carry learning curves gets its figure
    curves = {f"curves-{r['task']}-{r['algorithm']}.png" for r in records if r.get("curves")}
    assert len(curves) == 20
    assert {p.name for p in out.iterdir()} == expected | {"leaderboard.html"} | curves
    for lay in layouts.LAYOUTS:
        for f in ("md", "csv", "latex", "json"):
            assert (out / f"leaderboard-{lay}.{EXTENSIONS[f]}").read_text() == render(records, f, lay, published=True)
    assert (out / "leaderboard.html").read_text() == render(records, "html", published=True)
    assert main(["leaderboard", "--store", str(store), "--format", "all"]) == 2  # needs --out
