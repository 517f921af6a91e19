"""Algorithms: EXP3 on synthetic bandits, O3SRL's switches and its response to the cost limit, BC."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import NonFiniteLoss, TaskContext, make_config
from o3bench.algorithms.o3srl.exp3 import Exp3, theory_eta
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.algorithms.core.budget import cost_threshold
from conftest import synthetic_data, train_o3srl

# ---------------------------------------------------------------- EXP3 on synthetic bandits


def _run_exp3_stochastic(means, rounds, seed):
    rng = np.random.default_rng(seed)
    k = len(means)
    bandit = Exp3(k, theory_eta(k, rounds))
    gen = torch.Generator().manual_seed(seed)
    regret = np.zeros(rounds)
    best = min(means)
    total = 0.0
    for t in range(rounds):
        p = bandit.probabilities()
        total += float(p @ means) - best  # pseudo-regret of the mixed play
        regret[t] = total
        arm = bandit.draw(gen)
        bandit.update(arm, float(rng.random() < means[arm]))  # Bernoulli loss
    return bandit, regret


def test_exp3_concentrates_on_best_arm_and_regret_is_sublinear():
    means = np.array([0.5, 0.4, 0.6, 0.2, 0.7])
    rounds = 8000
    bandit, regret = _run_exp3_stochastic(means, rounds, seed=0)
    p = bandit.probabilities()
    assert p.argmax() == 3 and p[3] > 0.6
    k = len(means)
    assert regret[-1] <= math.sqrt(2 * rounds * k * math.log(k))  # EXP3's bound at the theory eta
    # Sublinear: the average regret keeps falling.
    assert regret[-1] / rounds < 0.5 * regret[rounds // 8 - 1] / (rounds // 8)


def test_exp3_regret_within_bound_against_an_adversary():
    # Oblivious adversary: the best arm switches halfway; the best fixed arm in hindsight is arm 1.
    k, rounds = 4, 6000
    losses = np.full((rounds, k), 0.8)
    losses[: rounds // 2, 0] = 0.1
    losses[:, 1] = 0.3
    losses[rounds // 2:, 2] = 0.0
    bandit = Exp3(k, theory_eta(k, rounds))
    gen = torch.Generator().manual_seed(3)
    expected_loss = 0.0
    for t in range(rounds):
        expected_loss += float(bandit.probabilities() @ losses[t])
        arm = bandit.draw(gen)
        bandit.update(arm, float(losses[t, arm]))
    best_fixed = losses.sum(0).min()
    assert expected_loss - best_fixed <= math.sqrt(2 * rounds * k * math.log(k))


def test_hedge_full_information_and_exploration_floor():
    bandit = Exp3(3, eta=0.5, exploration=0.3)
    for _ in range(200):
        bandit.update_full(np.array([1.0, 0.0, 1.0]))
    p = bandit.probabilities()
    assert p.argmax() == 1
    assert p.min() >= 0.3 / 3 - 1e-12  # gamma / K floor
    assert abs(p.sum() - 1) < 1e-12


def test_exp3_rejects_bad_parameters():
    with pytest.raises(ValueError):
        Exp3(0, 0.1)
    with pytest.raises(ValueError):
        Exp3(3, 0.1, exploration=1.5)


# ---------------------------------------------------------------- O3SRL

_data = synthetic_data


def _o3srl(overrides, cost_limit, steps=600, data=None, seed=0):
    return train_o3srl(overrides, cost_limit, steps, data, seed)


def _expected_lambda(algo):
    return float(np.dot(algo.bandit.probabilities(), algo.arms))


def test_tight_limit_pushes_lambda_above_smallest_arm():
    """Every transition costs 1 and the limit is 0: the lambda-player must leave lambda = 0. With no
    cost at all, raising lambda only adds +lambda*threshold to the Lagrangian, so lambda = 0 wins.
    Two arms {0, 5}, a larger eta and a faster critic make 50 rounds enough to see the direction."""
    fast = {"num_arms": 2, "eta": "0.5", "steps_per_round": 20, "lr": 1e-3}
    tight = _o3srl(fast, cost_limit=0.0, steps=1000, data=_data(cost=1.0))
    p_tight = tight.bandit.probabilities()
    assert p_tight[1] > 0.8
    loose = _o3srl(fast, cost_limit=40.0, steps=1000, data=_data(cost=0.0))
    p_loose = loose.bandit.probabilities()
    assert p_loose[0] > 0.5 > p_tight[0]
    played_late = [e["arm"] for e in tight.round_log[len(tight.round_log) // 2:]]
    assert np.mean(played_late) > 0.7  # the lambda actually played is mostly the large arm


SWITCHES = [
    {},
    {"arm_feedback": "split_critics"},
    {"arm_feedback": "cost_violation"},
    {"lambda_learner": "hedge", "arm_feedback": "split_critics"},
    {"lambda_learner": "hedge", "arm_feedback": "cost_violation"},
    {"lambda_learner": "ogd"},
    {"lambda_learner": "fixed", "fixed_arm": 2},
    {"critic_mode": "single"},
    {"critic_mode": "separate", "cost_target_twin": "min", "cost_read_twin": "min"},
    {"critic_mode": "separate", "cost_target_twin": "max", "bc_normaliser": "lagrangian"},
    {"critic_mode": "single", "arm_feedback": "split_critics", "cost_read_twin": "mean"},
    {"arm_feedback": "cost_violation", "oracle": "iql"},
    {"oracle": "iql", "critic_mode": "single", "iql_feedback": "state_value"},
    {"time_limits": "terminal"},
    {"threshold_mapping": "osrl_scaled"},
    {"feedback_normalization": "fixed_bounds"},
    {"feedback_normalization": "none"},
    {"threshold_mapping": "raw", "shaping_constant": False},
    {"eta": "theory_half", "exploration": 0.1},
    {"eta": "0.2"},
    {"warm_start": False, "steps_per_round": 20},
    {"output_policy": "uniform_mixture", "mixture_snapshots": 3},
    {"state_norm": False, "reward_scale": 1.0},
]


@pytest.mark.parametrize("overrides", SWITCHES, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "defaults")
def test_every_switch_trains_and_logs_rounds(overrides):
    algo = _o3srl(overrides, cost_limit=5.0, steps=100)
    cfg = algo.config
    rounds = 100 // cfg.steps_per_round
    assert len(algo.round_log) == rounds
    for entry in algo.round_log:
        if cfg.feedback_normalization == "none":  # the raw value, unclipped
            assert entry["feedback"] == entry["raw_feedback"]
        else:
            assert 0.0 <= entry["feedback"] <= 1.0
        assert 0.0 <= entry["lambda"] <= cfg.lambda_max
    if cfg.lambda_learner == "fixed":
        assert {e["arm"] for e in algo.round_log} == {2}
        assert algo.lam == algo.arms[2]
    action = algo.act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    report = algo.report()
    assert report["rounds"] == rounds and len(report["arms"]) == cfg.num_arms


def test_invalid_switches_fail_with_the_allowed_values():
    cls = algorithms.get("o3srl")
    with pytest.raises(ValueError, match="lagrangian_critic, split_critics"):
        make_config(cls.Config, {"arm_feedback": "oracle_magic"})
    with pytest.raises(ValueError, match="hedge needs"):
        make_config(cls.Config, {"lambda_learner": "hedge"})
    with pytest.raises(ValueError, match="did you mean 'num_arms'"):
        make_config(cls.Config, {"num_arm": 3})


def test_arm_grid_and_theory_eta():
    algo = _o3srl({}, cost_limit=5.0, steps=10)
    assert np.allclose(algo.arms, [0, 1.25, 2.5, 3.75, 5])
    assert algo.bandit.eta == pytest.approx(math.sqrt(2 * math.log(5) / (5 * 1)))


@pytest.mark.parametrize("mapping,expected", [("osrl_scaled", 0.0317), ("matched", 0.05), ("raw", 0.05)])
def test_per_step_threshold_matches_protocol_table(mapping, expected):
    assert cost_threshold(5.0, 0.99, 100, "bootstrap", mapping).per_step == pytest.approx(expected, abs=5e-5)
    assert cost_threshold(5.0, 0.99, 1000, "bootstrap", "osrl_scaled").per_step == pytest.approx(0.0050, abs=5e-5)


def test_threshold_value_follows_the_time_limit_rule():
    """OSRL's qc_thres = kappa (1 - gamma^T) / ((1 - gamma) T) is the matched value under terminal time
    limits; bootstrapped critics estimate the infinite-horizon sum, so their value is kappa / (T (1 - gamma))."""
    terminal = cost_threshold(10.0, 0.99, 300, "terminal")
    assert terminal.value == pytest.approx(10.0 * (1 - 0.99**300) / (0.01 * 300), rel=1e-9)
    boot = cost_threshold(10.0, 0.99, 300, "bootstrap")
    assert boot.per_step == terminal.per_step == pytest.approx(10.0 / 300)
    assert boot.value == pytest.approx(10.0 / 300 / 0.01)
    with pytest.raises(ValueError, match="bootstrap, terminal"):
        cost_threshold(10.0, 0.99, 300, "truncate")
    with pytest.raises(ValueError, match=">= 0"):
        cost_threshold(-1.0, 0.99, 300)
    with pytest.raises(ValueError, match="now called 'osrl_scaled'"):
        make_config(algorithms.get("o3srl").Config, {"threshold_mapping": "osrl"})


def test_cost_read_twin_max_is_pessimistic_for_the_cost_critic_only():
    """cost_read_twin = max: where the feedback (and the actor) read the cost critic, its twins combine
    with max; the reward critic's still with min."""
    algo = _o3srl({"critic_mode": "separate", "cost_read_twin": "max"}, cost_limit=5.0, steps=40)
    oracle = algo.oracle
    assert oracle.read_twin == {"reward": "min", "cost": "max"}
    assert oracle.target_twin == {"reward": "min", "cost": "mean"}
    states = _data().obs[:64]
    with torch.no_grad():
        obs = oracle.normalise(states)
        pi = oracle.actor(obs)
        twins = oracle.twins(obs, pi)
        c1, c2 = twins["cost"]
        r1, r2 = twins["reward"]
    assert oracle.value(states, "cost") == pytest.approx(float(torch.maximum(c1, c2).mean()), rel=1e-6)
    assert oracle.value(states, "reward") == pytest.approx(float(torch.minimum(r1, r2).mean()), rel=1e-6)
    plain = _o3srl({"critic_mode": "separate", "cost_read_twin": "min"}, cost_limit=5.0, steps=40)
    assert plain.oracle.read_twin["cost"] == "min"
    cfg = make_config(algorithms.get("o3srl").Config, {})
    # the defaults measured in the README
    assert (cfg.critic_mode, cfg.cost_target_twin, cfg.cost_read_twin) == ("separate", "mean", "max")
    with pytest.raises(ValueError, match="set critic_mode = 'single'"):
        make_config(algorithms.get("o3srl").Config, {"oracle": "torchrl_td3bc"})


def test_lagrangian_feedback_on_a_hand_made_batch():
    """The default feedback is the critic's mean Q(s, pi(s)) of the shaped reward; with cost 1 on every
    step, a critic trained under a larger lambda reports a smaller (better for the lambda-player) value."""
    values = {}
    for arm in (0, 4):
        algo = _o3srl({"lambda_learner": "fixed", "fixed_arm": arm, "feedback_normalization": "none"},
                      cost_limit=0.0, steps=400, data=_data(cost=1.0))
        batch = _data(cost=1.0).sample(256, torch.Generator().manual_seed(0))
        raw = algo.arm_losses(batch)
        assert np.isfinite(raw[arm]) and np.isnan(np.delete(raw, arm)).all()
        values[arm] = raw[arm]
    assert values[4] < values[0]


def test_checkpoint_round_trip_continues_identically():
    data = _data()
    a = _o3srl({}, cost_limit=5.0, steps=60, data=data)
    state = a.state_dict()
    cls = algorithms.get("o3srl")
    b = cls(a.config, a.ctx, a.seed)
    b.prepare(data)
    b.load_state_dict(state)
    batch = data.sample(64, torch.Generator().manual_seed(9))
    ma, mb = a.update(batch), b.update(batch)
    assert ma == mb
    assert np.array_equal(a.bandit.probabilities(), b.bandit.probabilities())
    obs = np.ones(4, dtype=np.float32)
    assert np.array_equal(a.act(obs), b.act(obs))


def test_nan_loss_raises_non_finite():
    data = _data()
    data.rewards[:] = float("nan")
    with pytest.raises(NonFiniteLoss, match="critic_loss"):
        _o3srl({}, cost_limit=5.0, steps=5, data=data)


# ---------------------------------------------------------------- BC

def test_bc_safe_keeps_only_trajectories_within_the_limit():
    n, episode = 400, 50
    costs = np.zeros(n, dtype=np.float32)
    costs[:episode] = 1.0  # the first episode costs 50, the others 0
    data = _data(n=n, episode=episode)
    data.costs = torch.as_tensor(costs)
    cls = algorithms.get("bc_safe")
    algo = cls(make_config(cls.Config, {"total_steps": 1}), TaskContext("Synthetic", 4, 2, 50, 10.0), 0)
    kept = algo.prepare(data)
    assert len(kept) == n - episode
    assert float(kept.costs.sum()) == 0.0
    bc_all = algorithms.get("bc_all")(make_config(cls.Config, {"total_steps": 1}),
                                      TaskContext("Synthetic", 4, 2, 50, 10.0), 0)
    assert len(bc_all.prepare(data)) == n
    strict = cls(make_config(cls.Config, {}), TaskContext("Synthetic", 4, 2, 50, 10.0), 0)
    data.costs = torch.ones(n)
    with pytest.raises(ValueError, match="no transition"):
        strict.prepare(data)


def test_bc_learns_the_behaviour_action():
    data = _data(n=1000)
    data.actions = torch.tanh(data.obs[:, :2])  # a deterministic behaviour policy
    cls = algorithms.get("bc_all")
    algo = cls(make_config(cls.Config, {"total_steps": 500, "hidden": 64}), TaskContext("Synthetic", 4, 2, 50, 10.0), 0)
    d = algo.prepare(data)
    gen = torch.Generator().manual_seed(0)
    for _ in range(500):
        metrics = algo.update(d.sample(256, gen))
    assert metrics["bc_loss"] < 0.01


def test_unknown_algorithm_suggests_closest():
    with pytest.raises(algorithms.UnknownAlgorithmError, match="did you mean 'bc_safe'"):
        algorithms.get("bc_saf")


# ---------------------------------------------------------------- oracles, fixed lambda, adaptive grid

@pytest.mark.parametrize("critic_mode", ["single", "separate"])
def test_iql_oracle_trains_behind_the_same_interface(critic_mode):
    algo = _o3srl({"oracle": "iql", "critic_mode": critic_mode}, cost_limit=5.0, steps=100)
    assert len(algo.round_log) == 10
    assert set(algo.oracle.modules()) >= {"actor", "critics", "values"}
    action = algo.act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)


def test_iql_value_is_an_upper_expectile_of_q():
    """With expectile 0.9, V(s) sits above most of the target Q(s, a) it is fitted to (IQL's in-support
    maximum), and the advantage-weighted actor leans to the higher-reward action (reward = obs0 + act0)."""
    algo = _o3srl({"oracle": "iql", "critic_mode": "single", "expectile": 0.9, "lambda_learner": "fixed", "fixed_arm": 0, "lr": 1e-3},
                  cost_limit=5.0, steps=600, data=_data(cost=0.0))
    batch = _data(cost=0.0).sample(512, torch.Generator().manual_seed(0))
    obs = algo.oracle.normalise(batch.obs)
    with torch.no_grad():
        q_target = torch.minimum(*algo.oracle.twins(obs, batch.actions, target=True)["shaped"])
        v = algo.oracle.values["shaped"](obs).squeeze(-1)
        pi = algo.oracle.actor(obs)
    assert float((q_target > v).float().mean()) < 0.4
    assert float(v.mean()) > float(q_target.mean())
    assert float(pi[:, 0].mean()) > 0.05


def test_fixed_lambda_baseline_plays_one_arm():
    cls = algorithms.get("fixed_lambda")
    cfg = make_config(cls.Config, {"fixed_arm": 3, "total_steps": 50, "hidden": 32, "batch_size": 32})
    algo = cls(cfg, TaskContext("Synthetic", 4, 2, 50, 5.0), 0)
    data = algo.prepare(_data())
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):
        algo.update(data.sample(32, gen))
    assert {e["lambda"] for e in algo.round_log} == {3.75}
    with pytest.raises(ValueError, match="fixed_lambda"):
        cls(make_config(cls.Config, {"lambda_learner": "exp3"}), TaskContext("S", 4, 2, 50, 5.0), 0)


def test_adaptive_grid_zooms_inside_the_range():
    algo = _o3srl({"grid": "adaptive", "grid_zoom_every": 10}, cost_limit=0.0, steps=400, data=_data(cost=1.0))
    history = algo.report()["grid_history"]
    assert len(history) == 1 + 3  # at rounds 10, 20 and 30 of 40: none at the last round
    widths = [g[-1] - g[0] for g in history]
    assert all(b == pytest.approx(a / 2) for a, b in zip(widths, widths[1:]))
    assert all(0.0 <= g[0] and g[-1] <= 5.0 + 1e-9 for g in history)


def _late_cost_data(n=2000, episode=50) -> TransitionData:
    """States carry the time step (obs0 = t / episode); steps in the second half of each episode cost 1.
    From a start state the discounted future cost is smaller than from an average state."""
    rng = np.random.default_rng(3)
    t = np.arange(n) % episode
    obs = np.column_stack([t / episode, rng.normal(size=(n, 3))]).astype(np.float32)
    nxt = np.column_stack([((t + 1) % episode) / episode, np.roll(obs[:, 1:], -1, axis=0)]).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    costs = (t >= episode // 2).astype(np.float32)
    timeouts = t == episode - 1
    return TransitionData(obs, act, np.zeros(n, np.float32), costs, nxt, np.zeros(n, bool), timeouts)


def test_start_indices_are_the_first_transition_of_each_episode():
    data = _late_cost_data()
    assert np.array_equal(data.start_indices(), np.arange(0, 2000, 50))
    assert np.all(data.obs[data.start_indices(), 0].numpy() == 0.0)


@pytest.mark.parametrize("states", ["initial", "batch"])
def test_feedback_reads_the_chosen_states(states):
    data = _late_cost_data()
    algo = _o3srl({"arm_feedback": "cost_violation", "feedback_states": states, "feedback_normalization": "none"},
                  cost_limit=0.0, steps=40, data=data)
    batch = data.sample(256, torch.Generator().manual_seed(1))
    expected_states = algo.start_states if states == "initial" else batch.obs
    assert np.allclose(algo.arm_losses(batch), -algo.arms * algo.oracle.value(expected_states, "cost"))
    assert algo.start_states.shape == (40, 4)


def test_initial_state_feedback_sees_less_cost_than_the_batch_when_costs_come_late():
    """The bias the switch exists for: the batch's states include the costly late steps, so a cost critic
    read on the batch over-states the cost a policy incurs from the start."""
    data = _late_cost_data()
    algo = _o3srl({"arm_feedback": "cost_violation", "lr": 1e-3}, cost_limit=0.0, steps=1500, data=data)
    batch = data.sample(2000, torch.Generator().manual_seed(1))
    assert algo.oracle.value(algo.start_states, "cost") < algo.oracle.value(batch.obs, "cost") - 1.0


def test_max_start_states_takes_an_even_subset():
    algo = _o3srl({"max_start_states": 8}, cost_limit=5.0, steps=10, data=_late_cost_data())
    assert algo.start_states.shape[0] == 8
    assert float(algo.start_states[:, 0].abs().max()) == 0.0


def test_critic_bias_tool_reads_batch_and_start_state_estimates(tiny_datasets):
    from o3bench.bench.diagnostics.critic_bias import measure

    out = measure("BallCircle", arm=4, steps=40, cost_limit=5.0, episodes=1, dataset=tiny_datasets["BallCircle"])
    assert out["lambda"] == 5.0 and [r["step"] for r in out["trace"]] == [10, 20, 30, 40]
    values = [v for r in out["trace"] for v in (r["Qc_minus_kappa_batch"], r["Qc_minus_kappa_start"])]
    assert all(np.isfinite(values)) and np.isfinite(out["realised_bootstrap"])
    assert out["realised"] == out["realised_bootstrap"] and out["bias_start"] == pytest.approx(
        out["estimate_start"] - out["realised_bootstrap"])
    assert out["episode_cost"] >= 0 and 0 <= out["dataset_cost_rate"] <= 1
    terminal = measure("BallCircle", arm=4, steps=20, cost_limit=5.0, episodes=1,
                       dataset=tiny_datasets["BallCircle"], readings=1, time_limits="terminal", cost_read_twin="min")
    assert (terminal["time_limits"], terminal["cost_read_twin"]) == ("terminal", "min") and len(terminal["trace"]) == 1
    assert terminal["realised"] == terminal["realised_terminal"]


def test_realised_values_of_the_two_backups():
    """A rollout that ran on past its time limit: the terminal value sums its first T steps, the
    bootstrap value all of them, each of (c - threshold) discounted from the start."""
    from o3bench.bench.diagnostics.critic_bias import realised_values

    costs = [1.0, 0.0, 1.0, 1.0]
    v = realised_values(costs, threshold=0.5, gamma=0.5, horizon=2)
    assert v["terminal"] == pytest.approx(0.5 - 0.5 * 0.5)
    assert v["bootstrap"] == pytest.approx(0.5 - 0.25 + 0.25 * 0.5 + 0.125 * 0.5)


def test_critic_mode_benchmark_runs_both_modes_side_by_side():
    from o3bench.bench.perf.critic_modes import measure

    rates = measure(blocks=1, block_steps=2)
    assert rates["single"] > 0 and rates["separate"] > 0
    assert rates["ratio_separate_to_single"] == pytest.approx(rates["separate"] / rates["single"])
