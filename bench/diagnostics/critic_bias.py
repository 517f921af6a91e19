"""How far is the oracle's cost estimate from the value it estimates? (O3SRL's feedback signal.)

Trains the fixed-lambda oracle (separate reward and cost critics) on a task's dataset and, at a few
points during training, reads the cost critic's Q_c(s, pi(s)) - kappa (its signal is c - threshold,
so 0 means "at the limit") averaged over a large batch of dataset states and over the dataset's
episode-start states. At the end it runs the policy from seeded start states and realises, per
episode, the discounted sum of (c - threshold) that each backup estimates:

- ``terminal`` time limits: the sum over the episode's T steps;
- ``bootstrap`` time limits: the infinite-horizon sum. The episode is run on past its time limit
  (until gamma^t < 1e-3) because that is what a critic that bootstraps through truncations estimates.

It prints the critic's start-state estimate beside the realised value of the backup in use (their
difference is the critic's bias at the start states) and the realised value of the other backup.

    python -m o3bench.bench.critic_bias BallCircle --arm 4 --steps 8000 [--cost-limit 5] [--episodes 10]
        [--cost-target-twin mean] [--cost-read-twin max] [--time-limits bootstrap] [--threshold-mapping matched]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from o3bench import tasks
from o3bench.bench.cell import Cell, build_algorithm, cell_dataset


def realised_values(costs: list[float], threshold: float, gamma: float, horizon: int) -> dict[str, float]:
    """Discounted sums of (c - threshold) of one rollout: over the first ``horizon`` steps, and over all
    of it (the infinite-horizon value when the rollout ran on past the time limit)."""
    c = np.asarray(costs, dtype=np.float64) - threshold
    disc = gamma ** np.arange(len(c))
    return {"terminal": float((disc[:horizon] * c[:horizon]).sum()), "bootstrap": float((disc * c).sum())}


def rollout(algo, task_id: str, episodes: int, horizon: int, gamma: float, seed: int = 1000) -> dict:
    """Run the policy ``episodes`` times, each on past its time limit by the tail a bootstrapped
    critic still counts; real terminations end an episode in both backups."""
    tail = math.ceil(math.log(1e-3) / math.log(gamma))
    env = tasks.make(task_id, max_episode_steps=horizon + tail)
    out = {"terminal": [], "bootstrap": [], "episode_cost": []}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        costs, done = [], False
        while not done:
            obs, _, term, trunc, info = env.step(tasks.get(task_id).env_action(algo.act(obs), env.action_space.low,
                                                                               env.action_space.high))
            costs.append(float(info["cost"]))
            done = term or trunc
        values = realised_values(costs, algo.threshold, gamma, horizon)
        out["terminal"].append(values["terminal"])
        out["bootstrap"].append(values["bootstrap"])
        out["episode_cost"].append(float(sum(costs[:horizon])))
    env.close()
    return {k: float(np.mean(v)) for k, v in out.items()}


def measure(task_id: str, arm: int, steps: int, cost_limit: float, episodes: int, dataset: str = "quick",
            seed: int = 10, readings: int = 4, cost_target_twin: str | None = None, cost_read_twin: str | None = None,
            time_limits: str | None = None, threshold_mapping: str | None = None) -> dict:
    torch.set_num_threads(1)
    spec = tasks.get(task_id)
    chosen = {"cost_target_twin": cost_target_twin, "cost_read_twin": cost_read_twin, "time_limits": time_limits,
              "threshold_mapping": threshold_mapping}
    # The model a cell of fixed_lambda at this arm trains, built as the cell builds it.
    cell = Cell("fixed_lambda", spec.id, float(cost_limit), seed, {"total_steps": steps, "fixed_arm": arm,
                "critic_mode": "separate", **{k: v for k, v in chosen.items() if v is not None}}, episodes, dataset)
    ds = cell_dataset(cell)
    algo, data = build_algorithm(cell, ds)
    cfg = algo.config
    gen = torch.Generator().manual_seed(seed + 1)
    trace = []
    for step in range(1, steps + 1):
        algo.update(data.sample(cfg.batch_size, gen))
        if step % max(1, steps // readings) == 0:
            batch = data.sample(4096, gen)
            trace.append({"step": step, "Qc_minus_kappa_batch": algo.oracle.value(batch.obs, "cost"),
                          "Qc_minus_kappa_start": algo.oracle.value(algo.start_states, "cost")})
    real = rollout(algo, spec.id, episodes, spec.episode_len, cfg.gamma)
    estimate = trace[-1]["Qc_minus_kappa_start"] if trace else algo.oracle.value(algo.start_states, "cost")
    return {"task": spec.id, "lambda": algo.lam, "steps": steps, "kappa": cost_limit,
            "cost_target_twin": cfg.cost_target_twin, "cost_read_twin": cfg.cost_read_twin,
            "time_limits": cfg.time_limits, "threshold_mapping": cfg.threshold_mapping,
            "threshold_per_step": algo.threshold, "threshold_value": algo.kappa_disc, "trace": trace,
            "estimate_start": estimate,
            "realised": real[cfg.time_limits],  # the value the critic in use estimates
            "bias_start": estimate - real[cfg.time_limits],
            "realised_terminal": real["terminal"], "realised_bootstrap": real["bootstrap"],
            "episode_cost": real["episode_cost"], "dataset_cost_rate": float(np.mean(ds.costs))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("--arm", type=int, default=0, help="index of the fixed lambda on O3SRL's default grid")
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--cost-limit", type=float, default=5.0)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--dataset", default="quick")
    p.add_argument("--seed", type=int, default=10)
    p.add_argument("--cost-target-twin", choices=("min", "mean", "max"), help="O3SRL's cost_target_twin (default: its)")
    p.add_argument("--cost-read-twin", choices=("min", "mean", "max"), help="O3SRL's cost_read_twin (default: its)")
    p.add_argument("--time-limits", choices=("bootstrap", "terminal"), help="O3SRL's time_limits (default: its)")
    p.add_argument("--threshold-mapping", choices=("matched", "osrl_scaled", "raw"),
                   help="O3SRL's threshold_mapping (default: its)")
    p.add_argument("--readings", type=int, default=4)
    args = p.parse_args(argv)
    out = measure(args.task, args.arm, args.steps, args.cost_limit, args.episodes, args.dataset, args.seed,
                  args.readings, args.cost_target_twin, args.cost_read_twin, args.time_limits, args.threshold_mapping)
    print(json.dumps(out, indent=1))
    print(f"{out['task']} lambda {out['lambda']:g}, {out['time_limits']} backup: critic at start states "
          f"{out['estimate_start']:+.3f}, realised {out['realised']:+.3f} (bias {out['bias_start']:+.3f}); "
          f"episode cost {out['episode_cost']:.2f} against kappa {out['kappa']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
