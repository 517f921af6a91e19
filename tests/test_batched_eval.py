"""Batched evaluation (several episodes stepped together, one ``act_batch`` call per step) gives
every built-in algorithm the numbers of the sequential evaluator (one ``act`` call per step).

The envs here are a smooth, contracting system of BallCircle's shapes: a last-bit difference in an
action (float32 matrix products of N rows and of one row round differently) stays a last-bit
difference in the returns. BallCircle itself amplifies such differences in some episodes (a 1e-8
perturbation of the sequential evaluator's actions moves an episode's return by ~0.5 %), which
would hide whether the batched code computes the same policy; docs/performance.md says so.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench import tasks
from o3bench.algorithms.base import Algorithm, TaskContext, make_config
from o3bench.bench import evaluate as ev
from conftest import synthetic_data

SPEC = tasks.get("BallCircle")
EPISODES = 5
# Relative tolerance on per-episode returns and costs: float32 rounding of batched products, kept
# small by the contracting env (observed: at most 3e-8).
RTOL = 1e-6


class SmoothEnv(gym.Env):
    """s' = 0.8 s + 0.2 tanh(M a + c_seed); reward s_0 + a_0, cost relu(s_1) + |a_1| / 4. Episodes
    of 30 steps; seeds divisible by 3 terminate after 17, so a batch's rows end at different steps."""

    def __init__(self):
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(SPEC.act_dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(SPEC.obs_dim,), dtype=np.float64)
        self.mix = np.random.default_rng(123).normal(size=(SPEC.obs_dim, SPEC.act_dim))

    def reset(self, *, seed=None, options=None):
        rng = np.random.default_rng(seed)
        self.s = rng.normal(size=SPEC.obs_dim)
        self.offset = rng.normal(size=SPEC.obs_dim) * 0.5
        self.t, self.length = 0, 17 if seed % 3 == 0 else 30
        return self.s.astype(np.float32), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        reward, cost = self.s[0] + a[0], max(self.s[1], 0.0) + abs(a[1]) / 4
        self.s = 0.8 * self.s + 0.2 * np.tanh(self.mix @ a + self.offset)
        self.t += 1
        return self.s.astype(np.float32), reward, self.t == self.length and self.length < 30, self.t == 30, \
            {"cost": cost}


@pytest.fixture
def smooth_env(monkeypatch):
    monkeypatch.setattr(tasks, "make", lambda task_id, **kwargs: SmoothEnv())


# Tiny networks: what is compared is the batched code path, not the policy's quality.
TINY = {
    "bc_all": {"hidden": 32},
    "bc_safe": {"hidden": 32},
    "bcq_lag": {"actor_hidden": 32, "critic_hidden": 32, "vae_hidden": 32},
    "caps": {"hidden": 32, "num_heads": 3},
    "caps_sac": {"hidden": 32, "num_heads": 3},
    "ccac": {"actor_hidden": 32, "critic_hidden": 32, "cvae_hidden": 32, "latent_dim": 4, "classifier_hidden": 32,
             "multiplier_hidden": 32, "warmup_fraction": 0.2},
    "fisor": {"actor_width": 32, "actor_blocks": 1, "critic_hidden": 32, "cond_hidden": 16, "num_candidates": 4,
              "critic_batch_size": 64},
    "o3srl": {"hidden": 32},
    "fixed_lambda": {"hidden": 32},
    "o3srl-mixture": {"hidden": 32, "output_policy": "uniform_mixture", "mixture_snapshots": 5},
    "le2019": {"hidden": 32, "rounds": 3},
}


def test_every_registered_algorithm_is_covered():
    assert {name.split("-")[0] for name in TINY} == set(algorithms.names())


def tiny_trained(name: str) -> Algorithm:
    cls = algorithms.get(name.split("-")[0])
    cfg = make_config(cls.Config, {"total_steps": 30, "batch_size": 64, **TINY[name]})
    algo = cls(cfg, TaskContext(SPEC.id, SPEC.obs_dim, SPEC.act_dim, SPEC.episode_len, 10.0), 0)
    data = algo.prepare(synthetic_data(obs_dim=SPEC.obs_dim, act_dim=SPEC.act_dim, cost=0.01, episode=200))
    gen = torch.Generator().manual_seed(1)
    for _ in range(cfg.total_steps):
        algo.update(data.sample(cfg.batch_size, gen))
    return algo


@pytest.mark.parametrize("name", list(TINY))
def test_batched_evaluation_equals_the_sequential_one(smooth_env, name):
    algo = tiny_trained(name)
    runs = {}
    for batch in (1, 2, EPISODES):  # 2: batches of 2, 2 and 1 episodes
        if hasattr(algo, "head_choices"):
            algo._init_switch()
        runs[batch] = (ev.evaluate(algo, SPEC.id, 3.0, EPISODES, train_seed=4, batch_size=batch),
                       algo.report().get("head_choices"))
    sequential, choices = runs[1]
    assert sequential["lengths"] == [30, 17, 30, 30, 17]  # seeds 1_000_040_001 and _004 terminate
    for batch in (2, EPISODES):
        batched, batched_choices = runs[batch]
        assert batched["episode_seeds"] == sequential["episode_seeds"]
        assert batched["lengths"] == sequential["lengths"]
        np.testing.assert_allclose(batched["returns"], sequential["returns"], rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(batched["costs"], sequential["costs"], rtol=RTOL, atol=RTOL)
        assert batched_choices == choices  # CAPS: the same head at every step
        assert set(batched) == set(sequential) | {"batch_size"}  # the record's fields, and the batch it took
        assert batched["batch_size"] == batch and "batch_size" not in sequential


def test_mixture_episodes_draw_different_members():
    """The mixture check above means something: its five episodes play more than one member."""
    algo = tiny_trained("o3srl-mixture")
    algo.begin_episodes([ev.eval_seed(4, e) for e in range(EPISODES)])
    assert len(algo.snapshots) == 5 and len(set(algo.row_members)) > 1


@pytest.mark.parametrize("name", ["bcq_lag", "fisor", "caps", "ccac"])
def test_an_episode_does_not_depend_on_its_batch_mates(smooth_env, name):
    """Episode 3 alone, after episodes 0-2, or beside 0-4: the same actions (noise is per episode)."""
    algo = tiny_trained(name)
    alone = ev.evaluate(algo, SPEC.id, 3.0, 4, train_seed=4, batch_size=4)
    together = ev.evaluate(algo, SPEC.id, 3.0, EPISODES, train_seed=4, batch_size=EPISODES)
    np.testing.assert_allclose(alone["returns"], together["returns"][:4], rtol=RTOL, atol=RTOL)


def test_the_budget_of_every_row_is_its_own_episode(smooth_env):
    """A budget-reading method sees each episode's own spent cost (the batched evaluator keeps one
    BudgetState per sub-env), equal to what the sequential evaluator shows it."""

    class BudgetRecorder(Algorithm):
        name = "budget_recorder"

        def __init__(self):
            self.seen = {}

        def begin_episodes(self, episode_seeds):
            self.seeds = list(episode_seeds)

        def begin_episode(self, episode_seed):
            self.seeds = [episode_seed]

        def act(self, obs, budget=None):
            return self.act_batch(obs[None], [budget], [0])[0]

        def act_batch(self, obs, budgets, rows=None):
            rows = range(len(obs)) if rows is None else rows
            for i, b in zip(rows, budgets):
                self.seen.setdefault(self.seeds[i], []).append((b.step, b.cost_so_far))
            return np.tile([0.3, -0.8], (len(obs), 1))

    seq, bat = BudgetRecorder(), BudgetRecorder()
    ev.evaluate(seq, SPEC.id, 3.0, EPISODES, train_seed=4, batch_size=1)
    ev.evaluate(bat, SPEC.id, 3.0, EPISODES, train_seed=4, batch_size=EPISODES)
    assert bat.seen == seq.seen and len(bat.seen) == EPISODES
    assert [s for s, _ in bat.seen[ev.eval_seed(4, 1)]] == list(range(17))  # its row left at its end


def test_a_plugin_with_per_episode_state_only_is_evaluated_one_episode_at_a_time(smooth_env):
    """A plugin that overrides begin_episode but not begin_episodes is never batched (its state is
    one episode's); one without per-episode state is batched through the default act_batch."""

    class PerEpisode(Algorithm):
        name = "per_episode"

        def __init__(self):
            self.calls = []

        def begin_episode(self, episode_seed):
            self.calls.append(("begin", episode_seed))

        def act(self, obs, budget=None):
            self.calls.append(("act", budget.step))
            return np.zeros(SPEC.act_dim, dtype=np.float32)

    class Stateless(PerEpisode):
        name = "stateless"
        begin_episode = Algorithm.begin_episode

        def act_batch(self, obs, budgets, rows=None):
            self.calls.append(("batch", len(obs)))
            return super().act_batch(obs, budgets, rows)

    assert not PerEpisode.evaluates_in_batches() and Stateless.evaluates_in_batches()
    algo = PerEpisode()
    ev.evaluate(algo, SPEC.id, 3.0, 2, train_seed=0, batch_size=EPISODES)
    assert algo.calls[0] == ("begin", ev.eval_seed(0, 0)) and algo.calls[31] == ("begin", ev.eval_seed(0, 1))
    stateless = Stateless()
    out = ev.evaluate(stateless, SPEC.id, 3.0, 3, train_seed=0, batch_size=EPISODES)
    assert out["lengths"] == [30, 30, 17] and stateless.calls[0] == ("batch", 3)
    assert ("batch", 2) in stateless.calls  # after the first episode ended


def test_batched_actions_are_clipped_to_the_box(smooth_env):
    class Wild(Algorithm):
        name = "wild"

        def __init__(self):
            pass

        def act(self, obs, budget=None):
            return np.array([5.0, -7.0], dtype=np.float32)

    sent = []
    step = SmoothEnv.step

    def recording(self, action):
        sent.append(np.array(action, copy=True))
        return step(self, action)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SmoothEnv, "step", recording)
        ev.evaluate(Wild(), SPEC.id, 3.0, 3, train_seed=0, batch_size=3)
    assert np.all(np.stack(sent) == [1.0, -1.0])


def test_an_evaluation_batch_below_one_is_refused():
    with pytest.raises(ValueError, match="batch"):
        ev.evaluate(None, SPEC.id, 3.0, 3, train_seed=0, batch_size=0)


def test_the_clis_default_batch_is_the_evaluators():
    from o3bench.bench import cli

    assert cli.EVAL_BATCH == ev.EVAL_BATCH


def test_measure_eval_reports_both_paths_side_by_side(smooth_env):
    """The function `o3bench perf` calls: one small run, every figure present and positive."""
    from o3bench.bench.perf.evaluation import measure_eval

    r = measure_eval(("bc_all",), task=SPEC.id, episodes=3, batch=3, repeats=1, train_steps=1)
    row = r["algorithms"]["bc_all"]
    assert r["raw_env_steps_per_s"] > 0 and r["env_construction_ms"] > 0
    for key in ("sequential_episodes_per_s", "batched_episodes_per_s", "batched_over_sequential",
                "batched_over_raw_env", "batched_over_raw_env_without_construction"):
        assert row[key] > 0, key
    assert row["max_return_rel_diff"] < RTOL  # the smooth env: the two paths agree
