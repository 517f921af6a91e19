"""CAPS (algorithms/caps.py): the test-time switch on hand values, what training gives the heads,
the fixed defects of the public code, checkpoints, and one training for every limit in the grid."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import BudgetState, TaskContext, make_config
from o3bench.algorithms.caps import advantage_weights, expectile_loss, head_mix, per_step_budget, select_head
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.bench.cell import Cell
from o3bench.bench.runner import run_grid
from o3bench.bench.store import Store

VARIANTS = ("caps", "caps_sac")
SMALL = {"hidden": 32, "batch_size": 64}


def _make(name: str, overrides: dict | None = None, obs_dim: int = 4, act_dim: int = 2, T: int = 100, seed: int = 0):
    cls = algorithms.get(name)
    cfg = make_config(cls.Config, {**SMALL, "total_steps": 100, **(overrides or {})})
    return cls(cfg, TaskContext("Synthetic", obs_dim, act_dim, T, 10.0), seed)


def _conflict_data(n: int = 4000, seed: int = 0) -> TransitionData:
    """Reward and cost conflict: r = 3·a_0, c = 1 where a_0 > 0; a_0 uniform in [-1, 1]."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    rew = (3.0 * act[:, 0]).astype(np.float32)
    cost = (act[:, 0] > 0).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[49::50] = True
    return TransitionData(obs, act, rew, cost, np.roll(obs, -1, axis=0), np.zeros(n, dtype=bool), timeouts)


def _train(algo, data: TransitionData, steps: int, seed: int = 1):
    data = algo.prepare(data)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        algo.update(data.sample(algo.config.batch_size, gen))
    return algo, data


# ------------------------------------------------------------------ the per-step budget and the switch

def test_per_step_budget_on_hand_values():
    # The paper's b_t = max(B_t, 0)(1 − γ^{T−t}) / ((1 − γ)(T − t)): B = 6 left at t = 40 of T = 100.
    assert per_step_budget(6.0, 40, 100, 0.99, "terminal") == pytest.approx(6 * (1 - 0.99**60) / (0.01 * 60))
    assert per_step_budget(6.0, 40, 100, 0.99, "terminal") == pytest.approx(4.528433576)
    assert per_step_budget(15.8, 0, 100, 0.99, "terminal") == pytest.approx(10.016689008)
    # Bootstrapped critics: the same spend per step, discounted over the infinite horizon.
    assert per_step_budget(6.0, 40, 100, 0.99, "bootstrap") == pytest.approx(6 / (60 * 0.01)) == pytest.approx(10.0)
    # An overspent budget is 0; past the episode's end one step is left.
    assert per_step_budget(-3.0, 40, 100, 0.99, "terminal") == 0.0
    assert per_step_budget(6.0, 120, 100, 0.99, "terminal") == pytest.approx(6.0)


def test_select_head_picks_the_best_feasible_head_else_the_least_costly():
    q = torch.tensor([3.0, 2.0, 1.0])
    cost = torch.tensor([9.0, 4.0, 1.0])
    assert select_head(q, cost, 100.0) == 0
    assert select_head(q, cost, 5.0) == 1
    assert select_head(q, cost, 4.0) == 2  # strict: Ĉ_k = b_t is infeasible
    assert select_head(q, cost, 0.5) == 2  # none feasible: the least costly
    assert select_head(torch.tensor([1.0, 5.0, 2.0]), torch.tensor([3.0, 2.0, 1.0]), 0.0) == 2


def test_head_mix_on_hand_values():
    assert head_mix(2).tolist() == [[1.0, 0.0], [0.0, 1.0]]
    assert head_mix(3).tolist() == [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    assert head_mix(5).tolist() == [[1.0, 0.0], [1.0, 0.5], [1.0, 1.0], [1.0, 1.5], [0.0, 1.0]]
    with pytest.raises(ValueError):
        head_mix(1)


def test_expectile_loss_on_hand_values():
    # τ = 0.7: a positive residual Q̄ − V weighs 0.7, a negative one 0.3 (V is pushed upwards).
    assert expectile_loss(torch.tensor([1.0, -1.0]), 0.7).item() == pytest.approx((0.7 + 0.3) / 2)
    assert expectile_loss(torch.tensor([2.0]), 0.7).item() == pytest.approx(0.7 * 4)
    assert expectile_loss(torch.tensor([-2.0]), 0.7).item() == pytest.approx(0.3 * 4)
    assert expectile_loss(torch.tensor([[1.0], [-1.0]]), 0.9).tolist() == pytest.approx([0.9, 0.1])


def test_advantage_weights_on_hand_values():
    advantage = torch.tensor([[0.0, 2.0], [1.0, -1.0]])  # A_r, A_c for two transitions
    w = advantage_weights(advantage, torch.tensor([3.0, 3.0]), 100.0, head_mix(3))
    e3, em3 = math.exp(3.0), math.exp(-3.0)
    # exp(3·2) = 403 is clipped to 100 before the heads mix it; the cost head reads only A_c.
    assert w[0].tolist() == pytest.approx([1.0, 100.0], rel=1e-6)
    assert w[1].tolist() == pytest.approx([1.0 + e3, 100.0 + em3], rel=1e-6)
    assert w[2].tolist() == pytest.approx([e3, em3], rel=1e-6)
    w = advantage_weights(advantage, torch.tensor([1.0, 2.0]), 100.0, head_mix(2))  # β_c of its own
    assert w.flatten().tolist() == pytest.approx([1.0, math.exp(2.0), math.exp(2.0), math.exp(-2.0)], rel=1e-6)


class _FixedActor(torch.nn.Module):
    """Three heads proposing fixed actions (a_0 = reward, a_1 = cost): rich and costly to poor and cheap."""

    actions = torch.tensor([[1.0, 0.9], [0.5, 0.4], [0.0, 0.1]])

    def forward(self, obs):
        return self.actions[:, None, :].expand(-1, len(obs), -1)


class _FixedCritic(torch.nn.Module):
    """Reward twins Q_r = a_0 and a_0 + 0.05; cost twins on −c: Q_{−c} = −10·a_1 and −12·a_1, so the
    pessimistic Ĉ_k = 12·a_1 = (10.8, 4.8, 1.2) and the optimistic one 10·a_1 = (9, 4, 1)."""

    def forward_repeated(self, states, actions, n):
        a0, a1 = actions[:, 0], actions[:, 1]
        return torch.stack([a0, a0 + 0.05, -10.0 * a1, -12.0 * a1])


@pytest.mark.parametrize("name", VARIANTS)
def test_the_switch_reads_the_budget_left(name):
    algo = _make(name, {"num_heads": 3, "time_limits": "terminal"})
    algo.prepare(_conflict_data(200))
    algo.actor, algo.critic = _FixedActor(), _FixedCritic()
    algo.critic_heads = 2
    obs = np.zeros(4, dtype=np.float32)

    def played(limit, spent=0.0, step=0):
        return algo.act(obs, BudgetState(step=step, cost_so_far=spent, cost_limit=limit, episode_len=100)).tolist()

    rich, middle, cheap = (a.tolist() for a in _FixedActor.actions)
    # Budget exhausted: no head is feasible, the least costly one plays.
    assert played(10.0, spent=12.0) == cheap
    assert played(10.0, spent=10.0, step=50) == cheap
    # A large budget: every head is feasible, the highest-reward one plays.
    assert played(1000.0) == rich
    # b_t = 10.02 lies between the heads' optimistic (9) and pessimistic (10.8) cost: the rich head is
    # out, and the best of the rest plays.
    assert 9.0 < algo.per_step_budget(BudgetState(0, 0.0, 15.8, 100)) < 10.8
    assert played(15.8) == middle
    assert algo.report()["head_choices"] == [1, 1, 2]


def test_a_clipped_switch_finds_no_head_feasible_once_the_budget_is_spent():
    q, cost = torch.tensor([2.0, 1.0]), torch.tensor([-0.01, -0.02])
    assert select_head(q, cost, 0.0) == 0  # the paper's F: both Ĉ_k lie below b_t = 0
    assert select_head(q, cost, 0.0, clip_at_zero=True) == 1  # max(Ĉ_k, 0) = 0 is not < 0: the least costly
    assert select_head(q, cost, 0.5, clip_at_zero=True) == 0  # budget left: the same as unclipped


class _ErringCritic(torch.nn.Module):
    """Cost twins that err below zero cost: Q_{−c} = 0.06 − 0.05·a_1 > 0, so Ĉ_k = (−0.015, −0.04, −0.055)
    for the rich, middle and cheap heads of ``_FixedActor``; Q_r = a_0."""

    def forward_repeated(self, states, actions, n):
        a0, qc = actions[:, 0], 0.06 - 0.05 * actions[:, 1]
        return torch.stack([a0, a0, qc, qc])


@pytest.mark.parametrize("name, public_clip", [("caps", False), ("caps_sac", True)])
def test_with_the_budget_spent_each_variant_switches_as_its_public_code(name, public_clip):
    """CAPS(SAC+BC)'s public switch tests max(Ĉ_k, 0) < b_t, CAPS(IQL)'s Ĉ_k < b_t: with the budget
    spent (b_t = 0) and every Ĉ_k below zero, the first plays the least costly head, the second the
    richest; ``clip_cost_at_zero`` turns either into the other, in ``act`` and ``act_batch`` alike."""
    rich, _, cheap = (a.tolist() for a in _FixedActor.actions)
    spent = BudgetState(step=50, cost_so_far=10.0, cost_limit=10.0, episode_len=100)
    for clip in (public_clip, not public_clip):
        overrides = {"num_heads": 3} if clip == public_clip else {"num_heads": 3, "clip_cost_at_zero": clip}
        algo = _make(name, overrides)
        algo.prepare(_conflict_data(200))
        algo.actor, algo.critic, algo.critic_heads = _FixedActor(), _ErringCritic(), 2
        expected = cheap if clip else rich
        assert algo.act(np.zeros(4, dtype=np.float32), spent).tolist() == pytest.approx(expected)
        assert algo.act_batch(np.zeros((2, 4), dtype=np.float32), [spent, spent]).tolist() == [pytest.approx(expected)] * 2


@pytest.mark.parametrize("form", ["public", "soft_reward"])
def test_the_sac_backups_place_the_entropy_term_as_configured(form):
    """``public`` (capssac.py): y = x + γ·m·Q̄' − α·log π' for reward and cost alike; ``soft_reward``:
    x + γ·m·(Q̄' − α·log π') for the reward, x + γ·m·Q̄' for −c. At a terminal (m = 0) they differ
    by the entropy term itself."""
    algo = _make("caps_sac", {"entropy_backup": form, "reward_scale": 0.5, "gamma": 0.9})
    data = algo.prepare(_conflict_data(200))
    batch = data.sample(8, torch.Generator().manual_seed(0))
    heads, b = algo.config.num_heads, 8
    log_prob = torch.full((heads, b), -1.5)
    algo.actor.sample = lambda obs, gen: (torch.zeros(heads, len(obs), 2), log_prob)
    algo._q_at_heads = lambda critic, obs, actions: torch.stack([torch.full((heads, b), 4.0), torch.full((heads, b), -2.0)])
    not_done = torch.tensor([1.0, 0.0] * 4)
    y = algo.critic_targets(batch, not_done, torch.tensor(0.2))
    reward, cost = 0.5 * batch.rewards, -batch.costs
    if form == "public":
        expected = (reward + 0.9 * not_done * 4.0 + 0.3, cost + 0.9 * not_done * -2.0 + 0.3)
    else:
        expected = (reward + 0.9 * not_done * (4.0 + 0.3), cost + 0.9 * not_done * -2.0)
    assert y.shape == (2, heads, b)
    assert torch.allclose(y[0], expected[0].expand(heads, b)) and torch.allclose(y[1], expected[1].expand(heads, b))


def test_an_unknown_entropy_backup_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="entropy_backup = 'inside' is not one of public, soft_reward"):
        _make("caps_sac", {"entropy_backup": "inside"})


# ------------------------------------------------------------------ training

def test_the_heads_act_differently_after_training_on_conflicting_data():
    config = {"reward_scale": 1.0, "gamma": 0.5, "lr": 1e-3, "actor_schedule": "none", "total_steps": 300}
    algo, data = _train(_make("caps", config), _conflict_data(), 300)
    with torch.no_grad():
        heads = algo.actor(data.obs[:500])  # (H, B, |A|)
    reward_head, cost_head = heads[0, :, 0].mean().item(), heads[1, :, 0].mean().item()
    # The reward head pushes a_0 up (reward), the cost head down (cost-free); data a_0 averages 0.
    assert reward_head > 0.3 and cost_head < -0.2, (reward_head, cost_head)


def test_the_sac_heads_act_differently_after_training_on_conflicting_data():
    algo, data = _train(_make("caps_sac", {"reward_scale": 1.0, "gamma": 0.5, "actor_lr": 1e-3, "total_steps": 150}),
                        _conflict_data(), 150)
    with torch.no_grad():
        heads = algo.actor(data.obs[:500])
    reward_head, cost_head = heads[0, :, 0].mean().item(), heads[1, :, 0].mean().item()
    assert reward_head > 0.3 and cost_head < -0.3, (reward_head, cost_head)


def test_every_heads_log_std_is_a_trained_parameter():
    """The public code's per-head log-stds sat in a Python list: never optimised, std stuck at 1."""
    algo = _make("caps", {"num_heads": 3})
    data = algo.prepare(_conflict_data(500))
    log_std = algo.actor.log_std
    assert log_std.shape == (3, 2)
    assert any(p is log_std for p in algo.actor.parameters())
    assert any(p is log_std for g in algo.actor_opt.param_groups for p in g["params"])
    assert "log_std" in algo.actor.state_dict()
    before = log_std.detach().clone()
    gen = torch.Generator().manual_seed(0)
    algo.update(data.sample(64, gen))
    grad = algo.actor.log_std.grad
    assert grad is not None and bool((grad.abs().sum(-1) > 0).all()), grad  # every head's row
    for _ in range(5):
        algo.update(data.sample(64, gen))
    assert bool(((algo.actor.log_std.detach() - before).abs().sum(-1) > 0).all())


def test_the_sac_heads_log_std_outputs_receive_gradients():
    algo = _make("caps_sac", {"num_heads": 3})
    data = algo.prepare(_conflict_data(500))
    algo.update(data.sample(64, torch.Generator().manual_seed(0)))
    grad = algo.actor.heads.weight.grad.view(3, 2, 2, -1)  # (head, mean | log_std, action, hidden)
    assert bool((grad[:, 1].abs().sum((-1, -2)) > 0).all())


def test_the_actor_learning_rate_follows_the_cosine_over_the_actual_run():
    algo = _make("caps", {"total_steps": 1000, "lr": 3e-4})
    assert algo.actor_lr(0) == pytest.approx(3e-4)
    assert algo.actor_lr(500) == pytest.approx(1.5e-4)
    assert algo.actor_lr(1000) == pytest.approx(0.0, abs=1e-12)
    assert _make("caps", {"actor_schedule": "none"}).actor_lr(1000) == 3e-4
    algo, _ = _train(_make("caps", {"total_steps": 10}), _conflict_data(300), 10)
    assert algo.actor_opt.param_groups[0]["lr"] == pytest.approx(3e-4 * 0.5 * (1 + math.cos(math.pi * 9 / 10)))


def test_the_sac_temperature_falls_while_the_policy_is_more_random_than_its_target():
    algo, _ = _train(_make("caps_sac", {"alpha_lr": 1e-2}), _conflict_data(500), 20)
    # A fresh policy's entropy (std ≈ 1) is far above the target −|A|: α must fall from 0.1.
    assert algo.report()["final_alpha"] < 0.1 * 0.9


# ------------------------------------------------------------------ checkpoints and the grid

@pytest.mark.parametrize("name", VARIANTS)
def test_save_and_restore_give_identical_actions_and_training(name):
    data = _conflict_data(500)
    a, prepared = _train(_make(name), data, 15)
    b = _make(name)
    b.prepare(data)
    buffer = io.BytesIO()  # through bytes, as the harness's checkpoints go (and no tensor is shared)
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b.load_state_dict(torch.load(buffer, weights_only=True))
    rng = np.random.default_rng(3)
    for obs in rng.normal(size=(5, 4)).astype(np.float32):
        for spent in (0.0, 5.0, 20.0):
            budget = BudgetState(step=10, cost_so_far=spent, cost_limit=10.0, episode_len=100)
            assert np.array_equal(a.act(obs, budget), b.act(obs, budget))
            for x, y in zip(a.head_estimates(torch.as_tensor(obs)), b.head_estimates(torch.as_tensor(obs))):
                assert torch.equal(x, y)
    # Training goes on identically from the restored state (targets, optimisers, generator included).
    gen_a, gen_b = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    for _ in range(3):
        ma = a.update(prepared.sample(64, gen_a))
        mb = b.update(prepared.sample(64, gen_b))
        assert ma == mb
    for (ka, pa), (kb, pb) in zip(a.actor.state_dict().items(), b.actor.state_dict().items()):
        assert ka == kb and torch.equal(pa, pb)


def test_caps_trains_once_for_all_its_limits_in_the_grid(tmp_path, tiny_datasets):
    config = {"total_steps": 20, "hidden": 32, "batch_size": 32}
    cells = [Cell("caps", "BallRun", k, 0, config, episodes=1, dataset=tiny_datasets["BallRun"]) for k in (0.0, 80.0)]
    with Store(tmp_path / "s.sqlite") as store:
        summary = run_grid(cells, store, tmp_path / "ck", log=lambda m: None)
        records = {r["cost_limit"]: r for r in store.records()}
    assert summary["ok"] == 2 and summary["trainings"] == 1
    assert len(list((tmp_path / "ck").glob("*.pt"))) == 1
    assert records[0.0]["checkpoint"]["file"] == records[80.0]["checkpoint"]["file"]
    assert [records[k]["training"]["trained"] for k in (0.0, 80.0)] == [True, False]
    for r in records.values():
        assert sum(r["algorithm_report"]["head_choices"]) == sum(r["evaluation"]["lengths"])
