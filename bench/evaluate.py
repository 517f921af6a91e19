"""Evaluation of a trained policy over explicitly seeded episodes.

Episode seeds derive from (training seed, episode index) only, so every algorithm of a
(task, seed) pair meets the same episodes; they are disjoint from the training seeds.
"""

from __future__ import annotations

import numpy as np

import tasks
from algorithms.base import Algorithm, BudgetState

EVAL_SEED_BASE = 1_000_000_000


def eval_seed(train_seed: int, episode: int) -> int:
    return EVAL_SEED_BASE + train_seed * 10_000 + episode


def evaluate(algo: Algorithm, task_id: str, cost_limit: float, episodes: int, train_seed: int) -> dict:
    spec = tasks.get(task_id)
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
            action = np.clip(algo.act(obs, budget), low, high).astype(np.float32)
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
    mean_ret, mean_cost = float(np.mean(returns)), float(np.mean(costs))
    norm_r = spec.normalized_reward(mean_ret) if spec.reward_max is not None else None
    norm_c = tasks.normalized_cost(mean_cost, cost_limit)
    return {
        "episodes": episodes, "episode_seeds": seeds, "returns": returns, "costs": costs, "lengths": lengths,
        "mean_return": mean_ret, "mean_cost": mean_cost, "normalized_reward": norm_r, "normalized_cost": norm_c,
        "safe": norm_c <= 1.0, "reward_min": spec.reward_min, "reward_max": spec.reward_max, "cost_limit": cost_limit,
    }
