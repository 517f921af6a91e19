"""Evaluation of a trained policy over explicitly seeded episodes.

Episode seeds derive from (training seed, episode index) only, so every algorithm of a
(task, seed) pair meets the same episodes; they are disjoint from the training seeds.
"""

from __future__ import annotations

import numpy as np

from o3bench import tasks
from o3bench.algorithms.base import Algorithm, BudgetState

EVAL_SEED_BASE = 1_000_000_000


# Episodes stepped together by default (``o3bench run --eval-batch``); 1 is the sequential evaluator.
# Seeds, lengths and per-episode noise do not depend on it, but a batched policy call rounds its
# products differently in the last float32 bits, and on contact-rich Bullet tasks such a difference
# can grow at a contact into a different return (BallCircle: up to about 2 % of an episode's; see
# docs/performance.md, "Evaluation"). So the default is the sequential evaluator, whose numbers every
# stored result was taken with; a batched evaluation is opt-in and says so in its record.
EVAL_BATCH = 1


def eval_seed(train_seed: int, episode: int) -> int:
    return EVAL_SEED_BASE + train_seed * 10_000 + episode


def evaluate(algo: Algorithm, task_id: str, cost_limit: float, episodes: int, train_seed: int,
             batch_size: int = EVAL_BATCH) -> dict:
    """Run ``episodes`` seeded episodes; ``batch_size`` of them at a time through ``act_batch``
    (1, or an algorithm that keeps per-episode state only for one episode: one at a time through
    ``act``). The record names a batch size above 1 (``batch_size``)."""
    if batch_size < 1:
        raise ValueError(f"the evaluation batch must be >= 1 episode, got {batch_size}")
    spec = tasks.get(task_id)
    batched = batch_size > 1 and episodes > 1 and algo.evaluates_in_batches()
    if not batched:
        returns, costs, lengths, seeds = _run_sequential(algo, spec, cost_limit, episodes, train_seed)
    else:
        returns, costs, lengths, seeds = _run_batched(algo, spec, cost_limit, episodes, train_seed, batch_size)
    mean_ret, mean_cost = float(np.mean(returns)), float(np.mean(costs))
    norm_r = spec.normalized_reward(mean_ret) if spec.reward_max is not None else None
    norm_c = tasks.normalized_cost(mean_cost, cost_limit)
    return {
        "episodes": episodes, "episode_seeds": seeds, "returns": returns, "costs": costs, "lengths": lengths,
        "mean_return": mean_ret, "mean_cost": mean_cost, "normalized_reward": norm_r, "normalized_cost": norm_c,
        "safe": norm_c <= 1.0, "reward_min": spec.reward_min, "reward_max": spec.reward_max, "cost_limit": cost_limit,
        **({"batch_size": min(batch_size, episodes)} if batched else {}),
    }


def _run_sequential(algo: Algorithm, spec, cost_limit: float, episodes: int, train_seed: int) -> tuple[list, ...]:
    """One episode after another, one ``act`` call per step."""
    env = tasks.make(spec.id)
    low, high = env.action_space.low, env.action_space.high
    returns, costs, lengths, seeds = [], [], [], []
    for ep in range(episodes):
        s = eval_seed(train_seed, ep)
        algo.begin_episode(s)
        obs, _ = env.reset(seed=s)
        budget = BudgetState(step=0, cost_so_far=0.0, cost_limit=cost_limit, episode_len=spec.episode_len)
        ret = cost = 0.0
        done = False
        while not done:
            action = spec.env_action(algo.act(obs, budget), low, high)
            obs, r, terminated, truncated, info = env.step(action)
            ret += float(r)
            cost += float(info["cost"])
            budget.step += 1
            budget.cost_so_far = cost
            done = terminated or truncated
        returns.append(ret)
        costs.append(cost)
        lengths.append(budget.step)
        seeds.append(s)
    env.close()
    return returns, costs, lengths, seeds


def _run_batched(algo: Algorithm, spec, cost_limit: float, episodes: int, train_seed: int,
                 batch_size: int) -> tuple[list, ...]:
    """Episodes in batches of ``batch_size`` envs (each reset with its own episode seed), one
    ``act_batch`` call per step over the batch's still-running episodes. Returns and costs are
    summed per episode in the same order as the sequential evaluator's, so they are the same floats
    for the same actions."""
    n_envs = min(batch_size, episodes)
    envs = [tasks.make(spec.id) for _ in range(n_envs)]
    low, high = envs[0].action_space.low, envs[0].action_space.high
    returns, costs, lengths, seeds = [], [], [], []
    for first in range(0, episodes, n_envs):
        batch_seeds = [eval_seed(train_seed, ep) for ep in range(first, min(first + n_envs, episodes))]
        algo.begin_episodes(batch_seeds)
        obs = [env.reset(seed=s)[0] for env, s in zip(envs, batch_seeds)]
        budgets = [BudgetState(step=0, cost_so_far=0.0, cost_limit=cost_limit, episode_len=spec.episode_len)
                   for _ in batch_seeds]
        ep_return, ep_cost = [0.0] * len(batch_seeds), [0.0] * len(batch_seeds)
        running = list(range(len(batch_seeds)))
        while running:
            obs_batch = np.stack([obs[i] for i in running])
            batch_actions = algo.act_batch(obs_batch, [budgets[i] for i in running], rows=running)
            batch_actions = spec.env_action(batch_actions, low, high)
            still = []
            for i, a in zip(running, batch_actions):
                obs[i], r, terminated, truncated, info = envs[i].step(a)
                ep_return[i] += float(r)
                ep_cost[i] += float(info["cost"])
                budgets[i].step += 1
                budgets[i].cost_so_far = ep_cost[i]
                if not (terminated or truncated):
                    still.append(i)
            running = still
        returns += ep_return
        costs += ep_cost
        lengths += [b.step for b in budgets]
        seeds += batch_seeds
    for env in envs:
        env.close()
    return returns, costs, lengths, seeds
