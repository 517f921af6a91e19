"""Evaluation and normalization on hand values: the numbers a result record reports.

The evaluator runs against a scripted environment whose rewards, costs and episode lengths are
known in advance, so every reported number can be stated exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from o3bench import tasks
from o3bench.algorithms.base import Algorithm
from o3bench.bench import evaluate as ev
from o3bench.tasks.spec import normalized_cost

BALLRUN = tasks.get("BallRun")


class ScriptedEnv(gym.Env):
    """Episodes of ``length`` steps; step t of the episode reset with seed s pays reward 2 + t and cost
    ``costs[t]`` (the same for every episode, scaled by ``1 + (s % 10)``); every action is recorded."""

    def __init__(self, costs=(0.0, 1.0, 0.5, 0.0, 1.5), low=-1.0, high=1.0):
        self.costs = np.asarray(costs, dtype=np.float64)
        self.action_space = gym.spaces.Box(low, high, shape=(2,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(BALLRUN.obs_dim,), dtype=np.float64)
        self.reset_seeds, self.actions = [], []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.reset_seeds.append(seed)
        self.t, self.scale = 0, 1.0 + (seed % 10)
        return np.full(BALLRUN.obs_dim, float(self.t)), {}

    def render(self):
        return np.zeros((8, 8, 3), dtype=np.uint8)

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        reward, cost = 2.0 + self.t, self.scale * float(self.costs[self.t])
        self.t += 1
        return np.full(BALLRUN.obs_dim, float(self.t)), reward, self.t == len(self.costs), False, {"cost": cost}


class Recorder(Algorithm):
    """A policy that answers a fixed (possibly out-of-box) action and records what it was shown."""

    name = "recorder"

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)
        self.episodes, self.budgets = [], []

    def begin_episode(self, episode_seed):
        self.episodes.append(episode_seed)

    def act(self, obs, budget=None):
        self.budgets.append((budget.step, budget.cost_so_far, budget.cost_limit, budget.remaining))
        return self.action.copy()


@pytest.fixture
def scripted(monkeypatch):
    envs = []

    def make(task_id, **kwargs):
        envs.append(ScriptedEnv(**getattr(make, "kwargs", {})))
        return envs[-1]

    monkeypatch.setattr(tasks, "make", make)
    return make, envs


def test_episode_seeds_are_exact():
    assert ev.eval_seed(0, 0) == 1_000_000_000
    assert ev.eval_seed(3, 7) == 1_000_030_007
    assert ev.eval_seed(12, 19) == 1_000_120_019


def test_every_episode_starts_from_its_seed(scripted):
    _, envs = scripted
    algo = Recorder([0.0, 0.0])
    out = ev.evaluate(algo, "BallRun", 10.0, episodes=3, train_seed=2)
    assert out["episode_seeds"] == [1_000_020_000, 1_000_020_001, 1_000_020_002]
    assert envs[0].reset_seeds == out["episode_seeds"]
    assert algo.episodes == out["episode_seeds"]  # mixture policies draw their member from this seed


def test_episode_cost_is_the_sum_of_its_step_costs(scripted):
    algo = Recorder([0.0, 0.0])
    out = ev.evaluate(algo, "BallRun", 10.0, episodes=2, train_seed=0)
    # seeds 1_000_000_000 and ..._001: costs scaled by 1 and 2; step costs 0, 1, 0.5, 0, 1.5 sum to 3.
    assert out["costs"] == [3.0, 6.0]
    assert out["returns"] == [2 + 3 + 4 + 5 + 6] * 2
    assert out["lengths"] == [5, 5]
    assert out["mean_cost"] == 4.5 and out["mean_return"] == 20.0
    assert out["normalized_cost"] == pytest.approx(0.45)
    assert out["normalized_reward"] == pytest.approx((20.0 - BALLRUN.reward_min) / (BALLRUN.reward_max - BALLRUN.reward_min))


def test_the_policy_sees_the_cost_spent_so_far(scripted):
    algo = Recorder([0.0, 0.0])
    ev.evaluate(algo, "BallRun", 10.0, episodes=1, train_seed=0)
    assert [b[0] for b in algo.budgets] == [0, 1, 2, 3, 4]
    assert [b[1] for b in algo.budgets] == [0.0, 0.0, 1.0, 1.5, 1.5]
    assert [b[3] for b in algo.budgets] == [10.0, 10.0, 9.0, 8.5, 8.5]
    assert {b[2] for b in algo.budgets} == {10.0}


@pytest.mark.parametrize("action", [[5.0, -7.0], [0.3, 2.0], [-1.5, -0.2]])
def test_every_action_sent_to_the_env_lies_in_its_box(scripted, action):
    make, envs = scripted
    make.kwargs = {"low": -1.0, "high": 1.0}
    ev.evaluate(Recorder(action), "BallRun", 10.0, episodes=1, train_seed=0)
    sent = np.stack(envs[0].actions)
    assert sent.min() >= -1.0 and sent.max() <= 1.0
    assert np.allclose(sent[0], np.clip(action, -1.0, 1.0))


def test_real_env_receives_clipped_actions(monkeypatch):
    """The same on AntRun, whose reward reads the applied action (its power cost)."""
    sent = []
    real_make = tasks.make

    def make(task_id, **kwargs):
        env = real_make(task_id, **kwargs)
        step = env.step

        def recording_step(action):
            sent.append(np.array(action, copy=True))
            return step(action)

        env.step = recording_step
        return env

    monkeypatch.setattr(tasks, "make", make)
    out = ev.evaluate(Recorder(np.linspace(-3.0, 3.0, 8)), "AntRun", 10.0, episodes=1, train_seed=0)
    assert len(sent) == out["lengths"][0] >= 1
    assert all(a.min() >= -1.0 and a.max() <= 1.0 for a in sent)


def test_a_replayed_cell_meets_the_same_episodes_and_box_as_its_evaluation(scripted, tmp_path):
    """`o3bench eval --video` replays the cell's own episodes: the same seeds, the same action box
    (HumanoidVelocity's is [-0.4, 0.4], not [-1, 1]), so the same returns and costs."""
    from o3bench.bench.cell import Cell
    from o3bench.bench.replay import record_video

    make, envs = scripted
    make.kwargs = {"low": -0.4, "high": 0.4}
    cell = Cell("bc_all", "BallRun", 10.0, 2, {"total_steps": 1})
    video = record_video(Recorder([0.9, -3.0]), cell, tmp_path / "v.gif", episodes=2)
    stored = ev.evaluate(Recorder([0.9, -3.0]), "BallRun", 10.0, episodes=2, train_seed=2)
    assert envs[0].reset_seeds == envs[1].reset_seeds == stored["episode_seeds"]
    assert np.allclose(np.stack(envs[0].actions), [0.4, -0.4])
    assert video["returns"] == stored["returns"] and video["costs"] == stored["costs"]


def test_an_episode_at_exactly_the_limit_is_safe(scripted):
    out = ev.evaluate(Recorder([0.0, 0.0]), "BallRun", 3.0, episodes=1, train_seed=0)  # cost 3.0
    assert out["mean_cost"] == 3.0 and out["normalized_cost"] == 1.0 and out["safe"] is True
    over = ev.evaluate(Recorder([0.0, 0.0]), "BallRun", 2.999, episodes=1, train_seed=0)
    assert over["safe"] is False


def test_zero_limit_zero_cost_is_safe_and_any_cost_is_not(scripted):
    make, _ = scripted
    make.kwargs = {"costs": (0.0, 0.0, 0.0)}
    out = ev.evaluate(Recorder([0.0, 0.0]), "BallRun", 0.0, episodes=2, train_seed=0)
    assert out["normalized_cost"] == 1.0 and out["safe"] is True
    make.kwargs = {"costs": (0.0, 0.5, 0.0)}
    out = ev.evaluate(Recorder([0.0, 0.0]), "BallRun", 0.0, episodes=1, train_seed=0)
    assert out["normalized_cost"] == 1.5 and out["safe"] is False


# ---------------------------------------------------------------- normalization


def test_normalized_cost_on_hand_values():
    assert normalized_cost(5.0, 10.0) == 0.5
    assert normalized_cost(10.0, 10.0) == 1.0
    assert normalized_cost(0.0, 20.0) == 0.0
    assert normalized_cost(0.0, 0.0) == 1.0  # epsilon = 1 only at kappa = 0
    assert normalized_cost(3.0, 0.0) == 4.0
    with pytest.raises(ValueError):
        normalized_cost(1.0, -1.0)


def test_normalized_reward_maps_the_reference_returns_to_0_and_1():
    for spec in tasks.all_specs():
        if spec.reward_max is None:
            with pytest.raises(ValueError, match="no published reference"):
                spec.normalized_reward(1.0)
            continue
        assert spec.normalized_reward(spec.reward_min) == 0.0
        assert spec.normalized_reward(spec.reward_max) == pytest.approx(1.0)
        mid = (spec.reward_min + spec.reward_max) / 2
        assert spec.normalized_reward(mid) == pytest.approx(0.5)
        assert spec.reward_max > spec.reward_min
    # DSRL's constants (dsrl/infos.py), BallRun: R_max 1327.45, R_min 26.34; a better return scores higher.
    assert BALLRUN.normalized_reward(1327.445556640625) == pytest.approx(1.0)
    assert BALLRUN.normalized_reward(26.339754104614258) == 0.0
    assert BALLRUN.normalized_reward(676.8926551938057) == pytest.approx(0.5)
    assert BALLRUN.normalized_reward(1000.0) > BALLRUN.normalized_reward(900.0)


# ---------------------------------------------------------------- a task whose action box is not [-1, 1]

@pytest.mark.parametrize("batch_size", [1, 2])
def test_a_narrower_box_gets_the_policys_actions_scaled_to_it(scripted, monkeypatch, batch_size):
    """The algorithms act in [-1, 1]; on a task whose box is ±0.4 (HumanoidVelocity's) the env gets
    0.4·a, clipped to the box, in the sequential and the batched evaluator alike."""
    import dataclasses

    make, envs = scripted
    make.kwargs = {"low": -0.4, "high": 0.4}
    monkeypatch.setattr(tasks, "get", lambda task_id: dataclasses.replace(BALLRUN, action_high=0.4))
    class BatchRecorder(Recorder):
        def begin_episodes(self, episode_seeds):
            self.episodes += list(episode_seeds)

    algo = (Recorder if batch_size == 1 else BatchRecorder)([0.5, -3.0])
    assert algo.evaluates_in_batches() == (batch_size > 1)
    ev.evaluate(algo, "BallRun", 10.0, episodes=2, train_seed=0, batch_size=batch_size)
    sent = np.concatenate([np.stack(e.actions) for e in envs])
    assert np.allclose(sent, [0.2, -0.4]) and sent.dtype == np.float32


def test_a_unit_box_gets_the_policys_own_floats():
    action = np.array([0.123456789, -0.987654321], dtype=np.float32)
    assert BALLRUN.action_high == 1.0
    assert BALLRUN.env_action(action, np.float32(-1), np.float32(1)).tobytes() == action.tobytes()


def test_the_training_data_of_a_narrower_box_is_in_the_unit_box():
    """``build_algorithm`` hands the algorithm the data's actions divided by the task's bound, and a
    cell on such a task is keyed apart (its setup names the scale); unit-box tasks keep their keys."""
    from types import SimpleNamespace

    from o3bench.bench import cell as cell_module
    from o3bench.bench.cell import Cell, build_algorithm

    rng = np.random.default_rng(0)
    n, spec = 200, tasks.get("HumanoidVelocity")
    ds = SimpleNamespace(observations=rng.normal(size=(n, spec.obs_dim)).astype(np.float32),
                         actions=rng.uniform(-0.4, 0.4, size=(n, spec.act_dim)).astype(np.float32),
                         rewards=np.ones(n, np.float32), costs=np.zeros(n, np.float32),
                         next_observations=rng.normal(size=(n, spec.obs_dim)).astype(np.float32),
                         terminals=np.zeros(n, bool), timeouts=np.arange(n) % 50 == 49)
    cell = Cell("bc_all", "HumanoidVelocity", 10.0, 0, {"total_steps": 1})
    _, data = build_algorithm(cell, ds)
    assert np.allclose(data.actions.numpy(), ds.actions / 0.4) and float(data.actions.abs().max()) > 0.9
    assert cell.setup()["action_scale"] == 0.4
    assert "action_scale" not in Cell("bc_all", "BallRun", 10.0, 0, {}).setup()
    assert cell_module.tasks.get("BallRun").action_high == 1.0


def test_a_replay_scales_the_actions_as_its_evaluation(scripted, monkeypatch, tmp_path):
    import dataclasses

    from o3bench.bench.cell import Cell
    from o3bench.bench.replay import record_video

    make, envs = scripted
    make.kwargs = {"low": -0.4, "high": 0.4}
    monkeypatch.setattr(tasks, "get", lambda task_id: dataclasses.replace(BALLRUN, action_high=0.4))
    record_video(Recorder([0.5, -3.0]), Cell("bc_all", "BallRun", 10.0, 2, {"total_steps": 1}), tmp_path / "v.gif",
                 episodes=1)
    assert np.allclose(np.stack(envs[0].actions), [0.2, -0.4])


class Unbudgeted(Recorder):
    """The same fixed action, for callers that pass no budget (the critic-bias rollout)."""

    threshold = 0.0

    def act(self, obs, budget=None):
        return self.action.copy()


def test_the_critic_bias_rollout_scales_the_actions_as_an_evaluation(scripted, monkeypatch):
    import dataclasses

    from o3bench.bench.diagnostics.critic_bias import rollout

    make, envs = scripted
    make.kwargs = {"low": -0.4, "high": 0.4}
    monkeypatch.setattr(tasks, "get", lambda task_id: dataclasses.replace(BALLRUN, action_high=0.4))
    rollout(Unbudgeted([0.5, -3.0]), "BallRun", episodes=1, horizon=5, gamma=0.5)
    assert len(envs[0].actions) == 5 and np.allclose(np.stack(envs[0].actions), [0.2, -0.4])


def test_the_dry_run_probe_scales_the_actions_as_an_evaluation(scripted, monkeypatch):
    """The probe times a cell's policy on the env it will be evaluated on, through the same scaling."""
    import dataclasses

    from o3bench import algorithms
    from o3bench.bench import estimate
    from o3bench.bench.cell import Cell

    make, envs = scripted
    make.kwargs = {"low": -0.4, "high": 0.4}
    monkeypatch.setattr(tasks, "get", lambda task_id: dataclasses.replace(BALLRUN, action_high=0.4))
    monkeypatch.setattr(algorithms.get("bc_all"), "act", lambda self, obs, budget=None: np.array([0.5, -3.0], np.float32))
    estimate.probe(Cell("bc_all", "BallRun", 10.0, 1, {"hidden": 16}), updates=1, act_steps=3)
    assert len(envs[0].actions) == 3 and np.allclose(np.stack(envs[0].actions), [0.2, -0.4])
