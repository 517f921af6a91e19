"""DSRL's post-processing filters and the dataset card."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.datasets import filters
from tasks.datasets.card import scatter_png
from tasks.datasets.schema import Dataset, DatasetError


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
