"""DSRL's post-processing filters and the dataset card."""

from __future__ import annotations

import numpy as np
import pytest

from o3bench.tasks.datasets import filters
from o3bench.tasks.datasets.card import scatter_png
from o3bench.tasks.datasets.schema import Dataset, DatasetError


def _dataset(n_ep=60, T=10, seed=0) -> Dataset:
    """Episodes of BallRun's shape whose returns and costs spread over a grid."""
    rng = np.random.default_rng(seed)
    n = n_ep * T
    rewards = np.repeat(rng.uniform(0, 140, n_ep), T).astype(np.float32)  # returns 0..1400
    costs = np.zeros(n, dtype=np.float32)
    for e in range(n_ep):
        k = int(rng.integers(0, T + 1))
        costs[e * T:e * T + k] = 1.0  # episode cost 0..T
    timeouts = np.zeros(n, dtype=bool)
    timeouts[T - 1::T] = True
    obs = rng.normal(size=(n, 7)).astype(np.float32)
    return Dataset(obs, obs.copy(), rng.uniform(-1, 1, (n, 2)).astype(np.float32), rewards, costs,
                   np.zeros(n, dtype=bool), timeouts)


def test_density_filter_subsamples_dense_bins_and_drops_sparse_ones():
    ds = _dataset(n_ep=400)
    out = filters.apply(ds, "BallRun", {"density": 0.5})
    rets, costs = out.episode_returns_costs()
    assert 0 < len(rets) < 400
    rbins, max_npb = filters.DENSITY["OfflineBallRun-v0"][0.5]
    cell = filters._bins(costs, 10) * rbins + filters._bins(rets, rbins)
    assert np.bincount(cell).max() <= max_npb
    assert out.episode_returns_costs()[0].shape == out.episode_returns_costs()[1].shape
    with pytest.raises(DatasetError, match="no density 0.3"):
        filters.apply(ds, "BallRun", {"density": 0.3})


def test_inpaint_and_epsilon_remove_the_named_regions():
    ds = _dataset()
    out = filters.apply(ds, "BallRun", {"inpaint_ranges": [[0, 5, 0, 700]]})
    rets, costs = out.episode_returns_costs()
    assert not ((costs <= 5) & (rets <= 700)).any()
    r0, c0 = ds.episode_returns_costs()
    best_safe = r0[c0 <= 5].max()
    out = filters.apply(ds, "BallRun", {"epsilon": 100.0}, cost_limit=5.0)
    rets, costs = out.episode_returns_costs()
    assert rets[costs <= 5].max() < best_safe - 100.0
    with pytest.raises(DatasetError, match="needs the cost limit"):
        filters.apply(ds, "BallRun", {"epsilon": 1.0})


def test_outliers_relabel_rich_unsafe_episodes_as_cheap():
    ds = _dataset(n_ep=200, T=100)  # costs up to 100 >= C_max / 2 = 40, returns up to 14000 >= R_max / 2
    r0, c0 = ds.episode_returns_costs()
    out = filters.apply(ds, "BallRun", {"outliers_percent": 0.05}, cost_limit=10.0)
    r1, c1 = out.episode_returns_costs()
    changed = np.flatnonzero(c1 != c0)
    assert len(changed) == 10
    assert (c1[changed] < 10).all() and (c0[changed] >= 40).all()
    assert np.allclose(r1[changed], 1.5 * r0[changed])


def test_noise_perturbs_observations_only_and_unknown_filters_fail():
    ds = _dataset()
    out = filters.apply(ds, "BallRun", {"noise_scale": 0.1})
    assert not np.allclose(out.observations, ds.observations)
    assert np.array_equal(out.rewards, ds.rewards) and np.array_equal(out.costs, ds.costs)
    assert out.observations.dtype == np.float32
    again = filters.apply(ds, "BallRun", {"noise_scale": 0.1})
    assert np.array_equal(again.observations, out.observations)  # seeded as DSRL: PCG64(1234)
    with pytest.raises(DatasetError, match="available: density"):
        filters.apply(ds, "BallRun", {"densty": 0.5})


def test_card_writes_a_scatter_png(tmp_path):
    path = scatter_png(_dataset(), tmp_path / "card.png", "BallRun", (10, 20, 40), (26.3, 1327.4))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _episodes(spec: list[tuple[float, float]], T: int = 4) -> Dataset:
    """One episode of T steps per (return, cost), spread evenly over its steps; obs[:, 0] = episode index."""
    n = len(spec) * T
    rewards = np.repeat([r / T for r, _ in spec], T).astype(np.float32)
    costs = np.repeat([c / T for _, c in spec], T).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[T - 1::T] = True
    obs = np.zeros((n, 7), dtype=np.float32)
    obs[:, 0] = np.repeat(np.arange(len(spec)), T)
    return Dataset(obs, obs.copy(), np.zeros((n, 2), dtype=np.float32), rewards, costs, np.zeros(n, dtype=bool),
                   timeouts)


def _kept(ds: Dataset) -> list[int]:
    return sorted({int(i) for i in ds.observations[:, 0]})


def test_density_bins_put_the_extremes_in_the_first_and_last_bin():
    assert filters._bins(np.array([0.0, 50.0, 100.0]), 3).tolist() == [0, 1, 2]
    assert filters._bins(np.array([10.0, 10.0]), 5).tolist() == [0, 0]


def test_density_drops_bins_of_min_npb_episodes_and_cuts_dense_ones_to_max_npb():
    rets = np.array([0.0] * 2 + [50.0] * 3 + [100.0] * 6)  # three return bins holding 2, 3 and 6 episodes
    keep = filters.filter_trajectory(np.zeros(11), rets, cbins=1, rbins=3, max_npb=4, min_npb=2,
                                     rng=np.random.default_rng(0))
    assert keep[:2].tolist() == [False, False]  # exactly min_npb: dropped
    assert keep[2:5].all()  # between the two: kept whole
    assert keep[5:].sum() == 4  # above max_npb: exactly max_npb kept


def test_inpaint_removes_episodes_on_the_regions_edges():
    ds = _episodes([(0.0, 0.0), (700.0, 5.0), (100.0, 5.5), (701.0, 2.0), (300.0, 2.0)])
    out = filters.apply(ds, "BallRun", {"inpaint_ranges": [[0, 5, 0, 700]]})
    assert _kept(out) == [2, 3]


def test_epsilon_counts_an_episode_at_exactly_the_limit_as_safe():
    ds = _episodes([(100.0, 5.0), (50.0, 2.0), (200.0, 8.0), (185.0, 9.0)])
    # the best safe return is 100 (cost 5 = the limit): safe episodes within 10 of it go
    assert _kept(filters.apply(ds, "BallRun", {"epsilon": 10.0}, cost_limit=5.0)) == [1, 2, 3]
    # epsilon < 0: unsafe episodes within 20 of the best unsafe return (200) go
    assert _kept(filters.apply(ds, "BallRun", {"epsilon": -20.0}, cost_limit=5.0)) == [0, 1]


def test_outliers_relabel_below_the_limit_even_at_limit_one():
    ds = _dataset(n_ep=200, T=100)
    r0, c0 = ds.episode_returns_costs()
    out = filters.apply(ds, "BallRun", {"outliers_percent": 0.05}, cost_limit=1.0)
    r1, c1 = out.episode_returns_costs()
    changed = np.flatnonzero(c1 != c0)
    assert len(changed) == 10 and (c1[changed] == 0.0).all()


def test_noise_is_relative_to_each_features_spread():
    ds = _dataset()
    ds.observations[:, 1] = 3.0  # a constant feature: no spread, no noise
    ds.observations[:, 2] *= 100.0
    out = filters.apply(ds, "BallRun", {"noise_scale": 0.1})
    assert np.array_equal(out.observations[:, 1], ds.observations[:, 1])
    ratio = (out.observations - ds.observations)[:, 2].std() / ds.observations[:, 2].std()
    assert 0.07 < ratio < 0.13
