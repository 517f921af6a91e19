"""Behaviour-zoo training speed: the task's environment alone, and the zoo's learner (SB3 PPO, or SAC
with ``learner=sac``) under the task's recipe beside recipe variants, side by side in one process (alternating one-rollout blocks, so machine
load hits every variant alike). Where PPO is far below the environment's rate, the gradient
epochs, not the physics, bound a member's budget.

    python -m o3bench.bench.perf.zoo HumanoidVelocity --variant hidden=64,64 n_envs=1 --variant batch_size=256
    python -m o3bench.bench.perf.zoo HumanoidVelocity --variant learner=sac n_envs=1 normalize_obs=false normalize_reward=false
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from o3bench import tasks
from o3bench.tasks import zoo


def env_rate(task_id: str, steps: int = 3000, seed: int = 0) -> float:
    """Environment steps per second under uniformly random actions, resets included."""
    env = tasks.make(task_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def measure(task_id: str, variants: dict[str, dict], blocks: int = 3, seed: int = 0) -> dict[str, float]:
    """Learner steps per second (rollouts plus updates) of each named recipe variant of the task's
    schedule; 2048 steps per block (one PPO rollout and its update), blocks alternating across
    variants. The first block of each (warm-up) is not counted."""
    torch.set_num_threads(1)
    base = zoo.SCHEDULES[tasks.get(task_id).id]
    models = {name: zoo.make_learner(task_id, replace(base, **recipe), seed)[0] for name, recipe in variants.items()}
    for model in models.values():
        if hasattr(model, "learning_starts"):
            model.learning_starts = 0  # SAC's steady state (one update per step), not its random warm-up
    elapsed = {name: 0.0 for name in variants}
    for block in range(blocks + 1):
        for name, model in models.items():
            t0 = time.perf_counter()
            model.learn(2048, reset_num_timesteps=False)
            if block:
                elapsed[name] += time.perf_counter() - t0
    return {name: 2048 * blocks / elapsed[name] for name in variants}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m o3bench.bench.perf.zoo", description=__doc__.split("\n\n")[0])
    ap.add_argument("task")
    ap.add_argument("--variant", nargs="+", action="append", default=[], metavar="KEY=VALUE",
                    help="a recipe variant (one or more KEY=VALUE); repeat for more variants")
    ap.add_argument("--blocks", type=int, default=3)
    args = ap.parse_args(argv)
    variants = {"task recipe": {}}
    for items in args.variant:
        variants[" ".join(items)] = zoo.parse_recipe(items)
    print(f"{args.task}: environment alone {env_rate(args.task):,.0f} steps/s (random actions, one thread)")
    rates = measure(args.task, variants, args.blocks)
    ref = rates["task recipe"]
    base = zoo.SCHEDULES[tasks.get(args.task).id]
    for name, rate in rates.items():
        learner = variants[name].get("learner", base.learner).upper()
        print(f"  {learner}, {name}: {rate:,.0f} steps/s ({rate / ref:.2f}x the task recipe)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
