"""O3SRL plays the game it claims to: the threshold means kappa, the actor answers lambda, the arm is
held for a round, a resume continues the same game, and the IQL oracle's feedback depends on the policy.

Each test here was run against a deliberately broken variant of the code; docs/testing.md lists the
mutations and which test caught each.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.budget import cost_threshold
from o3bench.algorithms.o3srl.exp3 import theory_eta
from o3bench.algorithms.o3srl.oracles import IQLOracle, TD3BCOracle
from o3bench.algorithms.core.sampling import Batch, TransitionData
from conftest import synthetic_data, train_o3srl


def _build(overrides: dict, cost_limit: float = 5.0, episode_len: int = 50, name: str = "o3srl", seed: int = 0):
    cls = algorithms.get(name)
    cfg = make_config(cls.Config, {"hidden": 32, "batch_size": 64, **overrides})
    return cls(cfg, TaskContext("Synthetic", 4, 2, episode_len, cost_limit), seed)


# ---------------------------------------------------------------- the threshold means kappa

def _constant_cost_data(cost: float, episode: int, n: int = 2000) -> TransitionData:
    """Every step costs ``cost``; episodes end by time limit only (no terminals)."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[episode - 1::episode] = True
    return TransitionData(obs, act, np.zeros(n, np.float32), np.full(n, cost, np.float32), np.roll(obs, -1, 0),
                          np.zeros(n, bool), timeouts)


def _learned_cost_excess(mapping: str, shaping_constant: bool) -> float:
    """Train the cost critic on data whose every episode costs exactly kappa (kappa / T per step) and read
    Q_c - threshold value at the policy. gamma 0.9, hard target copies and lr 3e-3 make 600 steps enough
    to converge (within 0.1 of the true value)."""
    kappa, horizon = 5.0, 10
    data = _constant_cost_data(kappa / horizon, horizon)
    algo = _build({"lambda_learner": "fixed", "fixed_arm": 2, "total_steps": 600, "gamma": 0.9, "tau": 1.0,
                   "lr": 3e-3, "threshold_mapping": mapping, "shaping_constant": shaping_constant},
                  cost_limit=kappa, episode_len=horizon)
    algo.prepare(data)
    gen = torch.Generator().manual_seed(1)
    for _ in range(600):
        algo.update(data.sample(64, gen))
    const = 0.0 if shaping_constant else algo.kappa_disc  # the critic's signal is c - threshold, or c
    return algo.oracle.value(data.obs[:512], "cost") - const


@pytest.mark.parametrize("shaping_constant", [True, False], ids=["shifted-signal", "plain-cost"])
def test_a_policy_spending_exactly_kappa_reads_zero_cost_excess(shaping_constant):
    """True Q_c = (kappa/T) / (1 - gamma) = 5.0 here, and the threshold value is the same number: the excess
    is 0. The OSRL-scaled mapping (the earlier default) puts the threshold value at kappa (1 - gamma^T) / (T (1 - gamma))
    = 3.26, so the same policy reads +1.74: it looks unsafe while spending exactly its budget."""
    assert abs(_learned_cost_excess("matched", shaping_constant)) < 0.2
    old = _learned_cost_excess("osrl_scaled", shaping_constant)
    assert old == pytest.approx(5.0 * 0.9**10 / (10 * 0.1), abs=0.3)


def test_terminal_time_limits_stop_the_backup_at_timeouts():
    """With time_limits = terminal a timeout ends the backup (OSRL's done); with bootstrap it does not."""
    batch = Batch(torch.zeros(3, 4), torch.zeros(3, 2), torch.zeros(3), torch.zeros(3), torch.zeros(3, 4),
                  torch.tensor([0.0, 1.0, 0.0]), torch.tensor([1.0, 0.0, 0.0]))
    assert batch.not_done("bootstrap").tolist() == [1.0, 0.0, 1.0]
    assert batch.not_done("terminal").tolist() == [0.0, 0.0, 1.0]
    algo = _build({"time_limits": "terminal"}, cost_limit=10.0, episode_len=300)
    assert algo.kappa_disc == pytest.approx(cost_threshold(10.0, 0.99, 300, "terminal").value)
    assert algo.kappa_disc == pytest.approx(10.0 * (1 - 0.99**300) / (0.01 * 300))  # OSRL's qc_thres


# ---------------------------------------------------------------- the actor answers lambda

def _priced_data(n: int = 2000) -> TransitionData:
    """Reward act0, cost 1 whenever act0 > 0: a larger lambda must push act0 down."""
    rng = np.random.default_rng(5)
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[49::50] = True
    return TransitionData(obs, act, act[:, 0].copy(), (act[:, 0] > 0).astype(np.float32), np.roll(obs, -1, 0),
                          np.zeros(n, bool), timeouts)


@pytest.mark.parametrize("critic_mode", ["separate", "single"])
def test_the_actor_trades_reward_for_cost_as_lambda_grows(critic_mode):
    data = _priced_data()
    mean_action = {}
    for arm in (0, 4):
        algo = train_o3srl({"lambda_learner": "fixed", "fixed_arm": arm, "critic_mode": critic_mode, "lr": 1e-3,
                            "reward_scale": 1.0, "alpha": 10.0}, cost_limit=0.0, steps=800, data=data)
        mean_action[arm] = float(algo.oracle.act(data.obs[:500])[:, 0].mean())
    assert mean_action[0] > 0.3  # lambda = 0: reward only, act0 up
    assert mean_action[4] < mean_action[0] - 0.3  # lambda = 5: each unit of act0 > 0 costs 5


def test_lambda_bc_is_set_by_the_reward_critic_alone():
    """TD3+BC's lambda_bc = alpha / mean|Q_r(s, pi(s))| with O3SRL's default bc_normaliser: the cost term's
    weight and offset do not move the RL/BC balance. The actor loss of one update, by hand."""
    torch.manual_seed(0)
    oracle = TD3BCOracle(4, 2, ["reward", "cost"], torch.Generator().manual_seed(0), hidden=16, policy_freq=1,
                         bc_critics=("reward",), read_twin={"cost": "max"})
    for group in oracle.critic_opt.param_groups:
        group["lr"] = 0.0  # the critics stay as they are, so the loss can be recomputed from them
    b = synthetic_data(n=64).sample(64, torch.Generator().manual_seed(2))
    with torch.no_grad():
        obs = oracle.normalise(b.obs)
        pi = oracle.actor(obs)
        q_r = oracle.twins(obs, pi)["reward"][0]  # TD3's actor follows the first twin
        q_c = torch.maximum(*oracle.twins(obs, pi)["cost"])
        lam = 3.0
        expected = -(2.5 / q_r.abs().mean()) * (q_r - lam * q_c).mean() + ((pi - b.actions) ** 2).mean()
    out = oracle.update(b, {"reward": b.rewards, "cost": b.costs + 7.0}, {"reward": 1.0, "cost": -lam})
    assert float(out["actor_loss"]) == pytest.approx(float(expected), rel=1e-5)


# ---------------------------------------------------------------- the arm is held for a round

def test_one_arm_is_drawn_per_round_and_held_for_its_m_steps():
    """EXP3 with full exploration draws uniformly each round: the arm changes between rounds, never
    within one, and the relabelled rewards use the arm of the round."""
    algo = _build({"total_steps": 400, "steps_per_round": 10, "exploration": 1.0})
    data = algo.prepare(synthetic_data())
    gen = torch.Generator().manual_seed(1)
    played = []
    for _ in range(400):
        batch = data.sample(64, gen)
        played.append(algo.arm)
        lam = algo.lam
        assert torch.equal(algo.signals(batch)["cost"], batch.costs - algo.threshold)
        assert lam == algo.arms[algo.arm]
        algo.update(batch)
    rounds = np.array(played).reshape(40, 10)
    assert (rounds == rounds[:, :1]).all()  # held for M steps
    assert len(set(rounds[:, 0])) == 5  # and redrawn between rounds
    assert [e["arm"] for e in algo.round_log] == list(rounds[:, 0])


# ---------------------------------------------------------------- a resume continues the same game

RESUMES = [({}, 60), ({}, 65),
           # Two zooms at rounds 5 and 10 of 16: a stop in the last phase (eta sized to its 6 rounds, not
           # the first phase's 5) shows whether eta is restored.
           ({"grid": "adaptive", "grid_zooms": 2, "eta": "theory"}, 110),
           ({"grid": "adaptive", "grid_zooms": 2, "eta": "theory"}, 115)]


@pytest.mark.parametrize("overrides,stop_at", RESUMES,
                         ids=["round-boundary", "mid-round", "adaptive-round-boundary", "adaptive-mid-round"])
def test_resume_continues_the_same_game(overrides, stop_at):
    """Stop after ``stop_at`` steps, rebuild from the checkpoint, continue: the bandit's weights, range,
    round index, eta, grid and every later round equal an uninterrupted run's."""
    steps = 160
    cfg = {"total_steps": steps, "eta": "0.5", **overrides}
    data = synthetic_data()
    gen = torch.Generator().manual_seed(4)
    batches = [data.sample(64, gen) for _ in range(steps)]
    straight = _build(cfg)
    straight.prepare(data)
    for b in batches:
        straight.update(b)
    first = _build(cfg)
    first.prepare(data)
    for b in batches[:stop_at]:
        first.update(b)
    state = first.state_dict()
    resumed = _build(cfg)
    resumed.prepare(data)
    resumed.load_state_dict(state)
    for b in batches[stop_at:]:
        resumed.update(b)
    assert resumed.round_log == straight.round_log
    assert np.array_equal(resumed.bandit.probabilities(), straight.bandit.probabilities())
    assert (resumed.feedback_lo, resumed.feedback_hi) == (straight.feedback_lo, straight.feedback_hi)
    assert resumed.bandit.eta == straight.bandit.eta and resumed.round_index == straight.round_index
    assert resumed.grid_history == straight.grid_history
    obs = np.ones(4, dtype=np.float32)
    assert np.array_equal(resumed.act(obs), straight.act(obs))


# ---------------------------------------------------------------- the lambda-player's learner

def test_running_range_grows_from_the_played_arm_only():
    """A bandit sees one value a round: with split_critics feedback (every arm's value computable) the
    running range must still come from the played arm's alone."""
    algo = train_o3srl({"arm_feedback": "split_critics", "steps_per_round": 10}, cost_limit=5.0, steps=10)
    raw = algo.round_log[0]["raw_feedback"]
    assert algo.feedback_lo == algo.feedback_hi == raw
    hedge = train_o3srl({"arm_feedback": "split_critics", "lambda_learner": "hedge"}, cost_limit=5.0, steps=10)
    assert hedge.feedback_hi > hedge.feedback_lo  # full information: every arm's value


def test_hedge_and_exp3_take_their_own_theory_rates():
    k, rounds = 5, 60
    exp3 = _build({"total_steps": rounds * 10})
    assert exp3.bandit.eta == pytest.approx(math.sqrt(2 * math.log(k) / (k * rounds)))
    hedge = _build({"total_steps": rounds * 10, "lambda_learner": "hedge", "arm_feedback": "split_critics"})
    assert hedge.bandit.eta == pytest.approx(math.sqrt(2 * math.log(k) / rounds))


@pytest.mark.parametrize("rounds", [60, 100])
def test_adaptive_grid_makes_grid_zooms_zooms_and_restarts_each_phase(rounds):
    """Five zooms by default, evenly inside the run; each restart sizes eta to its phase and learns the
    feedback range afresh (so the first round after a zoom sits at the middle of its range)."""
    algo = train_o3srl({"grid": "adaptive", "steps_per_round": 2}, cost_limit=0.0, steps=rounds * 2,
                       data=synthetic_data(cost=1.0))
    history = algo.report()["grid_history"]
    assert len(history) == 1 + 5
    every = rounds // 6
    assert algo.zoom_every == every
    last_phase = rounds - 5 * every
    assert algo.bandit.eta == pytest.approx(theory_eta(5, last_phase))
    for zoom in range(1, 6):
        assert algo.round_log[zoom * every]["feedback"] == 0.5


def test_feedback_normalization_none_passes_raw_values():
    algo = train_o3srl({"feedback_normalization": "none", "eta": "0.01"}, cost_limit=5.0, steps=50)
    assert all(e["feedback"] == e["raw_feedback"] for e in algo.round_log)
    assert any(not 0.0 <= e["feedback"] <= 1.0 for e in algo.round_log)


# ---------------------------------------------------------------- IQL plays the game too

def _iql_pair(feedback: str):
    data = _priced_data()
    runs = {}
    for arm in (0, 4):
        runs[arm] = train_o3srl({"oracle": "iql", "critic_mode": "separate", "lambda_learner": "fixed",
                                 "fixed_arm": arm, "iql_feedback": feedback, "lr": 1e-3, "reward_scale": 1.0},
                                cost_limit=0.0, steps=300, data=data)
    return data, runs


def test_iql_feedback_differs_between_arms_whose_actors_differ():
    data, runs = _iql_pair("policy_q")
    states = data.obs[:512]
    acts = {arm: runs[arm].oracle.act(states) for arm in runs}
    assert float((acts[0] - acts[4]).abs().mean()) > 0.05  # lambda shaped the two actors differently
    for critic in ("reward", "cost"):
        assert abs(runs[0].oracle.value(states, critic) - runs[4].oracle.value(states, critic)) > 1e-3
    # V(s) alone never queries the actor: with separate critics both arms read the very same numbers,
    # which is why that reading is refused for a lambda-player.
    for critic in ("reward", "cost"):
        runs[0].oracle.iql_feedback = runs[4].oracle.iql_feedback = "state_value"
        assert runs[0].oracle.value(states, critic) == runs[4].oracle.value(states, critic)
    with pytest.raises(ValueError, match="depends on the data alone"):
        make_config(algorithms.get("o3srl").Config, {"oracle": "iql", "iql_feedback": "state_value"})


@pytest.mark.parametrize("mode, expected", [("upper", 1.4), ("mean", 1.0), ("lower", 0.6)])
def test_a_separate_iql_cost_value_is_the_expectile_iql_cost_expectile_names(mode, expected):
    """Two equally likely actions, cost 1 and 0, at every state, γ = 0.5: the τ-expectile of Q_c(s, ·) is
    τ + γ·V_c, so V_c = τ/(1 − γ): 1.4 at τ = 0.7 (``upper``, the reward's expectile: the costly action
    weighs most), 1.0 at 0.5 (``mean``), 0.6 at 1 − τ (``lower``). The reward critic keeps τ whatever
    the mode."""
    gen = torch.Generator().manual_seed(0)
    oracle = IQLOracle(2, 1, ["reward", "cost"], torch.Generator().manual_seed(1), hidden=32, lr=3e-3, gamma=0.5,
                       tau=0.05, iql_cost_expectile=mode)
    for _ in range(300):
        obs = torch.randn(256, 2, generator=gen)
        act = torch.where(torch.rand(256, 1, generator=gen) < 0.5, -1.0, 1.0)
        batch = Batch(obs, act, torch.zeros(256), (act[:, 0] > 0).float(), torch.randn(256, 2, generator=gen),
                      torch.zeros(256), torch.zeros(256))
        oracle.update(batch, {"reward": batch.rewards, "cost": batch.costs}, {"reward": 1.0, "cost": -1.0})
    assert oracle.value_expectiles["reward"] == 0.7
    with torch.no_grad():
        v_cost = oracle.values["cost"](oracle.normalise(torch.randn(512, 2, generator=gen))).mean().item()
    assert v_cost == pytest.approx(expected, abs=0.12)


def test_an_unknown_iql_cost_expectile_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="iql_cost_expectile = 'max' is not one of upper, lower, mean"):
        make_config(algorithms.get("o3srl").Config, {"oracle": "iql", "iql_cost_expectile": "max"})
    with pytest.raises(ValueError, match="iql_cost_expectile = 'max' is not one of upper, lower, mean"):
        IQLOracle(2, 1, ["reward", "cost"], torch.Generator().manual_seed(0), hidden=8, iql_cost_expectile="max")


@pytest.mark.parametrize("rule", ["min", "mean", "max"])
def test_the_cost_target_twin_rule_is_the_backup_s(rule):
    """The cost critic's bootstrap target combines its target twins by ``target_twin``; the reward critic's
    stays TD3's min. One update's critic loss, by hand from the same noise."""
    gen = torch.Generator().manual_seed(0)
    oracle = TD3BCOracle(4, 2, ["reward", "cost"], gen, hidden=16, target_twin={"cost": rule})
    b = synthetic_data(n=64).sample(64, torch.Generator().manual_seed(2))
    noise_gen = torch.Generator()
    noise_gen.set_state(gen.get_state())
    combine = {"min": torch.minimum, "max": torch.maximum, "mean": lambda x, y: 0.5 * (x + y)}
    with torch.no_grad():
        obs, nxt = oracle.normalise(b.obs), oracle.normalise(b.next_obs)
        noise = (torch.randn(b.actions.shape, generator=noise_gen) * 0.2).clamp(-0.5, 0.5)
        next_act = (oracle.actor_target(nxt) + noise).clamp(-1.0, 1.0)
        expected = torch.zeros(())
        for name, rule_of in (("reward", torch.minimum), ("cost", combine[rule])):
            target = b.rewards + 0.99 * b.not_done("bootstrap") * rule_of(*oracle.twins(nxt, next_act, target=True)[name])
            q1, q2 = oracle.twins(obs, b.actions)[name]
            expected = expected + ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
    out = oracle.update(b, {"reward": b.rewards, "cost": b.rewards}, {"reward": 1.0, "cost": -1.0})
    assert float(out["critic_loss"]) == pytest.approx(float(expected), rel=1e-5)


@pytest.mark.parametrize("critic_mode", ["separate", "single"])
def test_feedback_carries_plus_lambda_kappa_when_the_reward_does_not(critic_mode):
    """Without the shaping constant in the relabelled reward, the feedback adds the +lambda kappa term
    itself: L = Q_r - lambda (Q_c - kappa) (separate) or Q_shaped + lambda kappa (single), kappa the
    threshold value."""
    algo = train_o3srl({"critic_mode": critic_mode, "shaping_constant": False, "lambda_learner": "fixed",
                        "fixed_arm": 3}, cost_limit=5.0, steps=20)
    batch = synthetic_data().sample(128, torch.Generator().manual_seed(3))
    raw = algo.arm_losses(batch)[3]
    lam, kappa, v = algo.lam, algo.kappa_disc, algo.oracle.value
    if critic_mode == "separate":
        expected = v(batch.obs, "reward") - lam * (v(batch.obs, "cost") - kappa)
    else:
        expected = v(batch.obs, "shaped") + lam * kappa
    assert kappa == pytest.approx(5.0 / 50 / 0.01) and raw == pytest.approx(expected, rel=1e-9)
