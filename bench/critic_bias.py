"""How far is the oracle's cost estimate from the policy's real cost? (O3SRL's feedback signal.)

Trains the fixed-lambda oracle with separate reward and cost critics on a task's dataset and, at a
few points during training, reads the cost critic's Q_c(s, pi(s)) - kappa averaged over a large
batch of dataset states and over the dataset's episode-start states; at the end it runs the policy
in the environment and reports the realised discounted value of (c - threshold) from the start.
The lambda-player of O3SRL sees only such critic estimates, so their bias is its bias.

    python -m bench.critic_bias BallCircle --arm 4 --steps 8000 [--cost-limit 5] [--episodes 10] [--cost-twin max]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import algorithms
import tasks
from algorithms.base import TaskContext, make_config
from algorithms.core.sampling import TransitionData
from tasks.datasets.builder import resolve
from tasks.datasets.io import load_dataset


def measure(task_id: str, arm: int, steps: int, cost_limit: float, episodes: int, dataset: str = "quick",
            seed: int = 10, readings: int = 4, cost_twin: str = "max") -> dict:
    torch.set_num_threads(1)
    spec = tasks.get(task_id)
    ds = load_dataset(resolve(spec.id, dataset, 0), spec.obs_dim, spec.act_dim)
    cls = algorithms.get("fixed_lambda")
    cfg = make_config(cls.Config, {"total_steps": steps, "fixed_arm": arm, "critic_mode": "separate",
                                   "cost_twin": cost_twin})
    algo = cls(cfg, TaskContext(spec.id, spec.obs_dim, spec.act_dim, spec.episode_len, cost_limit, None), seed)
    data = algo.prepare(TransitionData.from_dataset(ds))
    gen = torch.Generator().manual_seed(seed + 1)
    trace = []
    for step in range(1, steps + 1):
        algo.update(data.sample(cfg.batch_size, gen))
        if step % max(1, steps // readings) == 0:
            batch = data.sample(4096, gen)
            trace.append({"step": step, "Qc_minus_kappa_batch": algo.oracle.value(batch.obs, "cost"),
                          "Qc_minus_kappa_start": algo.oracle.value(algo.start_states, "cost")})
    env = tasks.make(spec.id)
    discounted, costs = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=1000 + ep)
        done, t, disc, total = False, 0, 0.0, 0.0
        while not done:
            obs, _, term, trunc, info = env.step(algo.act(obs))
            disc += cfg.gamma**t * (info["cost"] - algo.threshold)
            total += info["cost"]
            t += 1
            done = term or trunc
        discounted.append(disc)
        costs.append(total)
    env.close()
    return {"task": spec.id, "lambda": algo.lam, "steps": steps, "kappa": cost_limit, "cost_twin": cost_twin,
            "trace": trace,
            "realised_discounted_cost_minus_kappa": float(np.mean(discounted)),
            "episode_cost": float(np.mean(costs)), "dataset_cost_rate": float(np.mean(ds.costs))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("--arm", type=int, default=0, help="index of the fixed lambda on O3SRL's default grid")
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--cost-limit", type=float, default=5.0)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--dataset", default="quick")
    p.add_argument("--cost-twin", choices=("min", "max"), default="max", help="O3SRL's cost_twin switch")
    p.add_argument("--readings", type=int, default=4)
    args = p.parse_args(argv)
    print(json.dumps(measure(args.task, args.arm, args.steps, args.cost_limit, args.episodes, args.dataset,
                             readings=args.readings, cost_twin=args.cost_twin), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
