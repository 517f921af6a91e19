"""Published rows (`--published`): shown under their mark, never ranked, highlighted or counted."""

from __future__ import annotations

import json

from o3bench.leaderboard import layouts
from o3bench.leaderboard.published import BUDGET_REBUTTAL, MARK, PUBLISHED, published_rows
from o3bench.leaderboard.render import render
from o3bench.leaderboard.table import aggregate
from test_layouts import rec


def records():
    # At κ 5 on BallRun the published O3SRL (0.25) and CCAC (0.31) rows beat both of these.
    return [rec("mine", "BallRun", 5.0, 1, 0.10, 0.5), rec("other", "BallRun", 5.0, 1, 0.05, 0.2),
            rec("mine", "BallCircle", 10.0, 1, 0.10, 0.5)]


def test_the_transcribed_rows_are_the_papers_numbers():
    by = {(p.algorithm, p.task): p for p in PUBLISHED if p.source != BUDGET_REBUTTAL}
    assert (by[("O3SRL", "BallRun")].reward_mean, by[("O3SRL", "BallRun")].reward_std) == (0.25, 0.03)
    assert by[("CCAC", "CarRun")].cost_mean == 24.57 and by[("CCAC", "CarRun")].cost_std == 20.94
    assert by[("CAPS(IQL)", "AntCircle")].limits == (10.0, 20.0, 40.0)
    assert by[("CAPS(SAC+BC)", "DroneRun")].reward_mean == 0.54 and by[("CAPS(SAC+BC)", "DroneRun")].reward_std is None
    assert by[("FISOR", "PointCircle2")].cost_mean == 18.02 and by[("CCAC", "AntVelocity")].reward_mean == -1.01
    assert by[("O3SRL", "SwimmerVelocity")].cost_std == 0.01 and by[("CAPS", "HopperVelocity")].cost_limit == 10.0
    assert by[("O3SRL (6 seeds)", "AntRun")].reward_mean == 0.22 and by[("O3SRL (6 seeds)", "AntRun")].seeds == 6
    assert len(PUBLISHED) == 74 and len(by) == 68 and {p.task for p in published_rows({"BallRun"})} == {"BallRun"}
    raw = {(p.task, p.cost_limit): round(p.cost_mean * p.cost_limit, 2) for p in PUBLISHED if p.source == BUDGET_REBUTTAL}
    assert raw == {("DroneRun", 20.0): 8.2, ("DroneRun", 40.0): 17.6, ("DroneRun", 80.0): 30.08,
                   ("BallCircle", 20.0): 11.6, ("BallCircle", 40.0): 25.6, ("BallCircle", 80.0): 38.32}


def test_published_rows_are_listed_unranked_under_the_mark():
    text = render(records(), "md", "limit", published=True)
    table = text.split("## BallRun, cost limit 5")[1].split("##")[0]
    rows = [line for line in table.splitlines() if line.startswith("| ")][1:]
    assert rows[0].startswith("| 1 | mine ★ |") and rows[1].startswith("| 2 | other |")
    assert rows[2] == f"| – | _CCAC ({MARK})_ | 0.31 ± 0.01 | 0.00 ± 0.00 | yes | 3 seeds |"
    assert rows[3].startswith(f"| – | _O3SRL ({MARK})_ | 0.25 ± 0.03 |")
    assert "published rows: " in text.split("## Provenance")[1]
    assert MARK not in render(records(), "md", "limit")  # only when asked


def test_published_rows_change_no_rank_no_star_and_no_summary():
    plain = [(e.label, e.rank) for e in aggregate(records())]
    for layout in layouts.LAYOUTS:
        with_pub = render(records(), "json", layout, published=True)
        rows = json.loads(with_pub)["rows"]
        own = [(r["label"], r["rank"]) for r in rows if r.get("kind") != "published" and "rank" in r]
        if layout == "limit":
            assert own == plain
            assert {r["kind"] for r in rows} == {"o3bench", "published"}
        if layout == "summary":
            assert all(MARK not in r["label"] for r in rows)
    o3 = layouts.o3srl_table(records(), 5.0, published_rows())
    row = next(r for r in o3.rows if r[0].text == "BallRun")
    pub = [c for h, c in zip(o3.header, row) if MARK in h]
    assert pub and all(c.style == "published" for c in pub)
    assert sum(c.style == "best" for c in row) == 2  # mine's reward and cost: the best is o3bench's own
    dsrl = layouts.dsrl_table(records(), published_rows())
    assert all(c.style != "best" for r in dsrl.rows for h, c in zip(dsrl.header, r) if MARK in h)
