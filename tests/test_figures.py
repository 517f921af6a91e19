"""The leaderboard's figures: learning curves from the records' ``curves``, the interval figure of
the aggregates (the numbers ``stats.aggregates`` computes, checked in what matplotlib is handed),
performance profiles (rliable's), same store -> same PNG and SVG bytes, and the CLI's outputs."""

from __future__ import annotations

import numpy as np
import pytest
from rliable import library as rly

from o3bench.leaderboard import plots, stats
from test_layouts import rec, store_records


def curves(base: float, steps=(10, 20, 30), late: bool = False) -> dict:
    out = {"every": 10, "step": list(steps), "metrics": {"loss": [base + 3 - i for i in range(len(steps))]}}
    if late:
        out["metrics"]["lam"] = [None] + [base] * (len(steps) - 1)
    return out


def curve_records() -> list[dict]:
    shared = {"shared": True}
    return [
        rec("o3srl", "BallRun", 5.0, 1, 0.2, 0.1, curves=curves(0.0, late=True), training={"shared": False}),
        rec("o3srl", "BallRun", 5.0, 2, 0.3, 0.2, curves=curves(2.0, late=True), training={"shared": False}),
        rec("o3srl", "BallRun", 10.0, 1, 0.4, 0.3, curves=curves(5.0), training={"shared": False}),
        # one shared training evaluated at two limits: a single series, the curve counted once per seed
        rec("bc_all", "BallRun", 5.0, 1, 0.5, 1.5, curves=curves(1.0), training=shared),
        rec("bc_all", "BallRun", 10.0, 1, 0.5, 0.9, curves=curves(1.0), training=shared),
        rec("bc_all", "BallCircle", 5.0, 1, 0.5, 0.9),  # written before curves existed
    ]


def store_with_curves() -> list[dict]:
    """The golden-file store, its O3SRL BallRun trainings carrying curves."""
    records = store_records()
    for r in records:
        if r["algorithm"] == "o3srl" and r["task"] == "BallRun":
            r["curves"] = curves(float(r["seed"]))
    return records


def test_curves_are_grouped_per_algorithm_task_and_limit_and_averaged_over_seeds():
    groups = plots.curve_groups(curve_records())
    assert set(groups) == {("o3srl", "BallRun"), ("bc_all", "BallRun")}
    assert set(groups[("o3srl", "BallRun")]) == {"κ=5", "κ=10"}
    assert list(groups[("bc_all", "BallRun")]) == ["every κ"] and list(groups[("bc_all", "BallRun")]["every κ"]) == [1]
    steps, mean, low, high = plots.curve_band(groups[("o3srl", "BallRun")]["κ=5"], "loss")
    assert steps.tolist() == [10, 20, 30]
    assert mean.tolist() == [4.0, 3.0, 2.0] and low.tolist() == [3.0, 2.0, 1.0] and high.tolist() == [5.0, 4.0, 3.0]
    steps, mean, _, _ = plots.curve_band(groups[("o3srl", "BallRun")]["κ=5"], "lam")
    assert np.isnan(mean[0]) and mean[1:].tolist() == [1.0, 1.0]  # absent in the first window: a gap


def test_curve_figure_draws_the_mean_and_the_band(tmp_path):
    (stem, caption, fig), = [f for f in plots.learning_curve_figures(curve_records()) if "o3srl" in f[0]]
    assert stem == "curves-BallRun-o3srl" and caption == "Learning curves: o3srl on BallRun"
    lam, loss = fig.axes[:2]  # panels in metric order
    assert loss.get_title() == "loss"
    by_label = {line.get_label(): line.get_ydata().tolist() for line in loss.get_lines()}
    assert by_label == {"κ=10 (1 seed)": [8.0, 7.0, 6.0], "κ=5 (2 seeds)": [4.0, 3.0, 2.0]}
    band = loss.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == 1.0 and band.max() == 5.0  # min–max over the two seeds
    import matplotlib.pyplot as plt

    plt.close(fig)
    assert [p.name for p in plots.learning_curves(curve_records(), tmp_path)] == ["curves-BallRun-bc_all.png",
                                                                                  "curves-BallRun-o3srl.png"]


def test_records_without_curves_draw_none():
    assert list(plots.learning_curve_figures(store_records())) == []


def test_the_interval_figure_draws_the_aggregates_numbers():
    records = [r for r in store_records() if r["algorithm"] != "partial"]  # 4 common cells x 2 seeds
    m = stats.score_matrices(records)
    agg = stats.aggregates(m, reps=200, seed=0)
    data = plots.interval_data(agg)
    assert sum(low < point < high for rows in data.values() for _, point, low, high in rows) >= 8  # real intervals
    assert list(data) == [*stats.METRICS, "safety_rate"]
    for metric, rows in data.items():
        assert [r[0] for r in rows] == sorted(agg, key=lambda lb: -agg[lb]["iqm"][0])
        assert all(r[1:] == agg[r[0]][metric] for r in rows)
    fig = plots.interval_figure(data, "test")
    labels = [t.get_text() for t in fig.axes[0].get_yticklabels()]
    for ax, (metric, rows) in zip(fig.axes, data.items()):
        ys = {float(t): t_label for t, t_label in zip(fig.axes[0].get_yticks(), labels)}
        bars = {ys[p.get_y() + p.get_height() / 2]: (p.get_x(), p.get_x() + p.get_width()) for p in ax.patches}
        ticks = {ys[float(np.mean(seg[:, 1]))]: seg[0, 0] for seg in ax.collections[0].get_segments()}
        for label, point, low, high in rows:
            assert bars[label] == pytest.approx((low, high), abs=1e-12), (metric, label)
            assert ticks[label] == pytest.approx(point, abs=1e-12), (metric, label)
    import matplotlib.pyplot as plt

    plt.close(fig)


def small_matrices() -> stats.ScoreMatrices:
    scores = {"a": np.array([[0.0, 0.5, 0.9], [0.2, 0.0, 1.1], [0.4, 0.6, 0.0]]),
              "b": np.array([[0.1, 0.1, 0.3], [0.0, 0.3, 0.2], [0.5, 0.2, 0.1]])}
    return stats.ScoreMatrices(["a", "b"], [("T", 5.0), ("U", 5.0), ("V", 5.0)], [[1, 2, 3]] * 3, scores,
                               {k: (v > 0).astype(float) for k, v in scores.items()})


def test_performance_profiles_are_rliables_on_a_small_score_matrix():
    m = small_matrices()
    taus, profiles, bands = stats.performance_profiles(m, reps=300, seed=4)
    assert taus[0] == 0.0 and taus[-1] == pytest.approx(1.1) and len(taus) == stats.PROFILE_POINTS
    for lb in m.labels:  # the point profile: the share of all runs (every cell) with score > τ
        assert profiles[lb].tolist() == [float((m.scores[lb] > t).mean()) for t in taus]
    with stats.seeded_numpy(4):
        want, want_bands = rly.create_performance_profile(m.scores, taus, reps=300)
    for lb in m.labels:
        np.testing.assert_array_equal(profiles[lb], want[lb])
        np.testing.assert_array_equal(bands[lb], want_bands[lb])
        assert bands[lb].shape == (2, len(taus)) and (bands[lb][0] <= bands[lb][1]).all()


def test_same_store_gives_the_same_png_and_svg_bytes(tmp_path):
    records = store_with_curves()
    first = plots.figures(records, tmp_path / "a", {"reps": 200, "seed": 0})
    second = plots.figures(records, tmp_path / "b", {"reps": 200, "seed": 0})
    names = sorted(p.name for p in first)
    assert names == ["aggregate-intervals.png", "aggregate-intervals.svg", "curves-BallRun-o3srl.png",
                     "performance-profiles.png", "performance-profiles.svg"]
    for a, b in zip(sorted(first), sorted(second)):
        assert a.read_bytes() == b.read_bytes(), a.name
    svg = (tmp_path / "a" / "aggregate-intervals.svg").read_text()
    assert "<dc:date>" not in svg and "Matplotlib v" not in svg


def test_cli_format_png_and_all_write_the_figures(tmp_path, capsys):
    from o3bench.bench.cli import main
    from o3bench.bench.store import Store

    store = tmp_path / "s.sqlite"
    with Store(store) as s:
        for r in store_with_curves():
            assert s.put(r) or r["status"] == "failed"
    assert main(["leaderboard", "--store", str(store), "--format", "png", "--out", str(tmp_path / "png")]) == 0
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["curves-BallRun-o3srl.png"]
    assert main(["leaderboard", "--store", str(store), "--format", "all", "--aggregates", "--bootstrap-reps", "100",
                 "--out", str(tmp_path / "all")]) == 0
    written = {p.name for p in (tmp_path / "all").iterdir()}
    assert {"aggregate-intervals.svg", "performance-profiles.png", "curves-BallRun-o3srl.png",
            "leaderboard.html"} <= written
    assert main(["leaderboard", "--store", str(store), "--format", "png"]) == 2
    assert "--format png writes one file per figure: pass --out DIR" in capsys.readouterr().err
