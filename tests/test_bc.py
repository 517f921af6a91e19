"""BC-All and BC-Safe on hand-made datasets, and the per-episode bookkeeping BC-Safe's filter reads."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.sampling import TransitionData


def _episodes(step_costs: list[list[float]], terminal_last: list[bool] | None = None) -> TransitionData:
    """One transition per listed step cost; episode i ends with a timeout (or a terminal where
    ``terminal_last[i]``). Observation 0 holds the episode's index, so kept episodes can be named."""
    costs, ep, terms, touts = [], [], [], []
    for i, cs in enumerate(step_costs):
        for j, c in enumerate(cs):
            last = j == len(cs) - 1
            costs.append(c)
            ep.append(i)
            term = bool(last and terminal_last and terminal_last[i])
            terms.append(term)
            touts.append(last and not term)
    n = len(costs)
    obs = np.zeros((n, 4), dtype=np.float32)
    obs[:, 0] = ep
    return TransitionData(obs, np.zeros((n, 2)), np.ones(n), np.asarray(costs), obs, np.asarray(terms),
                          np.asarray(touts))


def _bc(name: str, limit: float, **cfg):
    cls = algorithms.get(name)
    return cls(make_config(cls.Config, {"total_steps": 1, **cfg}), TaskContext("Synthetic", 4, 2, 3, limit), 0)


def test_episode_costs_are_the_sum_of_each_episodes_step_costs():
    data = _episodes([[1.0, 2.0], [0.5, 0.5, 0.5], [4.0]], terminal_last=[True, False, False])
    assert data.episode_ids().tolist() == [0, 0, 1, 1, 1, 2]
    assert data.episode_costs().tolist() == [3.0, 3.0, 1.5, 1.5, 1.5, 4.0]
    assert data.start_indices().tolist() == [0, 2, 5]


def test_a_terminal_ends_an_episode_as_a_timeout_does():
    data = _episodes([[1.0], [2.0, 2.0], [0.0]], terminal_last=[True, True, False])
    assert data.episode_costs().tolist() == [1.0, 4.0, 4.0, 0.0]


def test_bc_safe_keeps_an_episode_at_exactly_the_limit():
    data = _episodes([[1.0, 1.0, 1.0], [1.0, 1.0, 1.01], [0.0, 0.0, 0.0]])  # costs 3, 3.01, 0
    algo = _bc("bc_safe", 3.0)
    kept = algo.prepare(data)
    assert sorted(set(kept.obs[:, 0].tolist())) == [0.0, 2.0]
    assert len(kept) == 6
    assert algo.report()["kept_fraction"] == pytest.approx(6 / 9)


def test_bc_safe_at_limit_zero_keeps_only_cost_free_episodes():
    data = _episodes([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 0.0]])
    kept = _bc("bc_safe", 0.0).prepare(data)
    assert sorted(set(kept.obs[:, 0].tolist())) == [0.0, 2.0]


def test_bc_all_keeps_everything_whatever_the_limit():
    data = _episodes([[5.0, 5.0], [0.0]])
    algo = _bc("bc_all", 0.0)
    assert len(algo.prepare(data)) == 3
    assert algo.report()["kept_fraction"] == 1.0


def test_bc_deploys_the_policy_it_trains_with_state_norm():
    """States far from the origin, normalised: the loss of a gradient step is measured on the very
    actions act() answers for those states (training and acting normalise the same way)."""
    gen = torch.Generator().manual_seed(0)
    n = 64
    obs = torch.randn(n, 4, generator=gen) * torch.tensor([0.5, 3.0, 1.0, 1.0]) + torch.tensor([20.0, -40.0, 5.0, 0.0])
    act = torch.tanh(torch.randn(n, 2, generator=gen))
    data = TransitionData(obs, act, torch.zeros(n), torch.zeros(n), obs, np.zeros(n), np.arange(n) % 16 == 15)
    algo = _bc("bc_all", 10.0, hidden=16, state_norm=True)
    algo.prepare(data)
    assert torch.allclose(algo.obs_mean, obs.mean(0)) and algo.obs_std.min() > 0.4
    for i in (0, 1, 2):
        deployed = algo.act(obs[i].numpy())
        expected = float(np.mean((deployed - act[i].numpy()) ** 2))
        batch = data.sample(1, gen)
        batch.obs, batch.actions = obs[i:i + 1], act[i:i + 1]
        assert algo.update(batch)["bc_loss"] == pytest.approx(expected, rel=1e-5)
