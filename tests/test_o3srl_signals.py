"""O3SRL's training signals on hand values, in every critic mode: r' = s r - lambda (c - threshold).

Only the public surface is read: O3SRL(config, ctx, seed), .lam, .threshold, .critic_names and
.signals(batch) -> {'shaped' | 'reward' | 'cost': tensor}.
"""

from __future__ import annotations

import itertools

import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.sampling import Batch

REWARDS = torch.tensor([1.0, 2.0, -1.0, 0.0])
COSTS = torch.tensor([0.0, 1.0, 1.0, 0.5])


def _batch() -> Batch:
    n = len(REWARDS)
    z = torch.zeros(n, 4)
    return Batch(z, torch.zeros(n, 2), REWARDS.clone(), COSTS.clone(), z, torch.zeros(n), torch.zeros(n))


def _algo(overrides: dict, limit: float = 10.0):
    cls = algorithms.get("o3srl")
    cfg = make_config(cls.Config, {"total_steps": 100, **overrides})
    return cls(cfg, TaskContext("Synthetic", 4, 2, 100, limit), 0), cfg


MODES = [{"critic_mode": m, "arm_feedback": f}
         for m, f in itertools.product(("single", "separate"), ("lagrangian_critic", "split_critics"))]


@pytest.mark.parametrize("mode", MODES, ids=lambda m: f"{m['critic_mode']}-{m['arm_feedback']}")
@pytest.mark.parametrize("lam", [0.0, 2.0])
@pytest.mark.parametrize("shaping_constant", [True, False])
def test_signals_on_hand_values(mode, lam, shaping_constant):
    algo, cfg = _algo({**mode, "shaping_constant": shaping_constant})
    algo.lam = lam
    shift = algo.threshold if shaping_constant else 0.0
    assert algo.threshold > 0
    out = algo.signals(_batch())
    assert set(out) == set(algo.critic_names)
    r = REWARDS * cfg.reward_scale
    if "shaped" in out:
        assert torch.allclose(out["shaped"], r - lam * (COSTS - shift))
    if "reward" in out:
        assert torch.allclose(out["reward"], r)
    if "cost" in out:
        assert torch.allclose(out["cost"], COSTS - shift)


@pytest.mark.parametrize("mode", MODES, ids=lambda m: f"{m['critic_mode']}-{m['arm_feedback']}")
def test_a_larger_lambda_penalises_costly_steps_more(mode):
    """The direction of lambda, in every mode: on a step that costs more than the threshold, a larger
    lambda lowers the shaped reward (or, with separate critics, the actor's weight on cost is -lambda)."""
    algo, cfg = _algo(mode)
    values = {}
    for lam in (0.0, 1.0, 3.0):
        algo.lam = lam
        out = algo.signals(_batch())
        if "shaped" in out:
            values[lam] = out["shaped"]
        else:  # separate critics: the actor maximises Q_r - lambda Q_c, the same combination per step
            values[lam] = out["reward"] - lam * out["cost"]
    costly = COSTS > algo.threshold
    assert costly.any()
    assert (values[3.0][costly] < values[1.0][costly]).all() and (values[1.0][costly] < values[0.0][costly]).all()
    assert torch.allclose(values[0.0], REWARDS * cfg.reward_scale)
