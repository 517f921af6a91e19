"""Evaluation speed: episodes per second of the sequential evaluator (one ``act`` call per step)
against the batched one (``act_batch`` over the episodes stepped together), side by side in one
process in alternating blocks, and the evaluation path's env steps per second against raw env
stepping (``env.step`` with uniform random actions, nothing else).

    python -m o3bench.bench.perf.evaluation [--algorithms fisor,o3srl] [--task BallCircle] [--episodes 10]
                                    [--batch 10] [--repeats 2]

The models have the algorithms' default networks after a few gradient steps on random data of the
task's shapes: an action costs the same whatever the weights. Figures are wall clock, with the
process's CPU seconds beside them (the steadier figure on a shared machine); the machine (CPU model,
cores, load average) is printed before and after.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from o3bench import algorithms
from o3bench import tasks
from o3bench.algorithms.base import Algorithm, TaskContext, make_config
from o3bench.bench import evaluate as ev
from o3bench.bench.perf.common import machine, random_data


def trained_model(name: str, task: str = "BallCircle", steps: int = 3, overrides: dict | None = None,
                  seed: int = 0) -> Algorithm:
    """``name`` with its default networks (plus ``overrides``) after ``steps`` gradient steps on random
    transitions of the task's shapes."""
    spec = tasks.get(task)
    cls = algorithms.get(name)
    cfg = make_config(cls.Config, {"total_steps": max(steps, 1), **(overrides or {})})
    ctx = TaskContext(spec.id, spec.obs_dim, spec.act_dim, spec.episode_len, float(spec.cost_limits[0]),
                      (spec.reward_min, spec.reward_max) if spec.reward_max is not None else None)
    algo = cls(cfg, ctx, seed)
    data = algo.prepare(random_data(5_000, spec.obs_dim, spec.act_dim, spec.episode_len, seed))
    gen = torch.Generator().manual_seed(seed + 1)
    for _ in range(steps):
        algo.update(data.sample(cfg.batch_size, gen))
    return algo


def _clock(fn) -> tuple[object, float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def env_construction(task: str, n: int) -> tuple[float, float]:
    """(wall, CPU) seconds per env of ``tasks.make`` + close, over n envs built side by side (what the
    batched evaluator pays per sub-env beyond stepping)."""
    def build() -> None:
        envs = [tasks.make(task) for _ in range(n)]
        for env in envs:
            env.close()

    _, wall, cpu = _clock(build)
    return wall / n, cpu / n


def raw_env_steps(task: str, steps: int, seed: int = 0) -> tuple[float, float]:
    """(wall, CPU) seconds of ``steps`` env.step calls with uniform random actions, resetting at
    each episode's end (the seeds are evaluation-like, so the episodes are comparable); the env is
    built before the clock starts."""
    env = tasks.make(task)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, size=(steps, len(low))).astype(np.float32)

    def run() -> None:
        env.reset(seed=ev.eval_seed(seed, 0))
        episode = 0
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                episode += 1
                env.reset(seed=ev.eval_seed(seed, episode))

    _, wall, cpu = _clock(run)
    env.close()
    return wall, cpu


def measure_eval(names: tuple[str, ...] = ("fisor", "o3srl"), task: str = "BallCircle", episodes: int = 10,
                 batch: int = 10, repeats: int = 2, train_steps: int = 3) -> dict:
    """Sequential (batch 1) against batched (``batch``) evaluation of each algorithm, and raw env
    stepping, in alternating blocks (``repeats`` rounds; the order within a round alternates).
    Rates use each path's total time over all rounds. Also the largest relative difference between
    the two paths' per-episode returns (float32 rounding; some tasks amplify it)."""
    spec = tasks.get(task)
    models = {n: trained_model(n, task, train_steps) for n in names}
    limit = float(spec.cost_limits[0])
    clock = {(n, path): [0.0, 0.0] for n in names for path in ("sequential", "batched")}
    clock["raw"] = [0.0, 0.0]
    clock["make"] = [0.0, 0.0]
    env_steps = {}
    returns = {}
    for r in range(repeats):
        for n in names:
            order = ("sequential", "batched") if r % 2 == 0 else ("batched", "sequential")
            for path in order:
                size = 1 if path == "sequential" else batch
                out, wall, cpu = _clock(lambda: ev.evaluate(models[n], task, limit, episodes, 0, batch_size=size))
                clock[n, path][0] += wall
                clock[n, path][1] += cpu
                env_steps[n] = sum(out["lengths"])
                returns[n, path] = np.asarray(out["returns"])
        wall, cpu = raw_env_steps(task, max(env_steps.values()))
        clock["raw"][0] += wall
        clock["raw"][1] += cpu
        wall, cpu = env_construction(task, batch)
        clock["make"][0] += wall / repeats
        clock["make"][1] += cpu / repeats
    raw_steps = max(env_steps.values()) * repeats
    raw_rate = raw_steps / clock["raw"][0]
    result = {"machine": machine(), "task": task, "episodes": episodes, "batch": batch, "repeats": repeats,
              "torch_threads": torch.get_num_threads(), "raw_env_steps_per_s": raw_rate,
              "raw_env_steps_per_cpu_s": raw_steps / max(clock["raw"][1], 1e-9),
              "env_construction_ms": 1e3 * clock["make"][0], "env_construction_cpu_ms": 1e3 * clock["make"][1],
              "algorithms": {}}
    for n in names:
        row = {}
        for path in ("sequential", "batched"):
            wall, cpu = clock[n, path]
            row[f"{path}_episodes_per_s"] = episodes * repeats / wall
            row[f"{path}_episodes_per_cpu_s"] = episodes * repeats / max(cpu, 1e-9)
            row[f"{path}_env_steps_per_s"] = env_steps[n] * repeats / wall
        row["batched_over_sequential"] = row["batched_episodes_per_s"] / row["sequential_episodes_per_s"]
        row["batched_over_raw_env"] = row["batched_env_steps_per_s"] / raw_rate
        # The same without the batch's env constructions (min(batch, episodes) envs per call, the
        # sequential path builds one): the stepping and policy cost alone against raw stepping.
        built = min(batch, episodes) - 1
        stepping = clock[n, "batched"][0] - repeats * built * clock["make"][0]
        row["batched_over_raw_env_without_construction"] = env_steps[n] * repeats / stepping / raw_rate
        seq, bat = returns[n, "sequential"], returns[n, "batched"]
        rel = np.abs(bat - seq) / np.maximum(np.abs(seq), 1e-12)
        row["max_return_rel_diff"] = float(rel.max())
        row["episodes_differing_over_1e-4"] = int((rel > 1e-4).sum())
        result["algorithms"][n] = row
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algorithms", default="fisor,o3srl", help="comma-separated algorithm names")
    p.add_argument("--task", default="BallCircle")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per block")
    p.add_argument("--batch", type=int, default=10, help="episodes stepped together on the batched path")
    p.add_argument("--repeats", type=int, default=2, help="rounds of alternating blocks")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    r = measure_eval(tuple(x.strip() for x in a.algorithms.split(",") if x.strip()), a.task, a.episodes, a.batch,
                     a.repeats)
    print(f"{r['task']}, {r['episodes']} episodes per block, batch {r['batch']}, {r['repeats']} rounds, 1 torch thread")
    print(f"  raw env.step (random actions): {r['raw_env_steps_per_s']:.0f} steps/s "
          f"({r['raw_env_steps_per_cpu_s']:.0f} per CPU-second); building an env {r['env_construction_ms']:.1f} ms "
          f"({r['env_construction_cpu_ms']:.1f} CPU)")
    for n, row in r["algorithms"].items():
        print(f"  {n}: sequential {row['sequential_episodes_per_s']:.2f} episodes/s "
              f"({row['sequential_episodes_per_cpu_s']:.2f} per CPU-second), batched "
              f"{row['batched_episodes_per_s']:.2f} ({row['batched_episodes_per_cpu_s']:.2f}): "
              f"x{row['batched_over_sequential']:.2f}; batched evaluation {row['batched_env_steps_per_s']:.0f} env "
              f"steps/s = {row['batched_over_raw_env']:.2f} of raw stepping "
              f"({row['batched_over_raw_env_without_construction']:.2f} without building its extra envs); "
              f"returns differ by at most {row['max_return_rel_diff']:.1e} (relative; "
              f"{row['episodes_differing_over_1e-4']} of {r['episodes']} episodes beyond 1e-4)")
    print(f"  machine at the end: {machine()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
