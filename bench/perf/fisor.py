"""FISOR's speed at standard shapes (obs 34, act 8), one torch thread, float32: gradient steps per
second of one ``update`` and actions per second of ``act`` (16 candidates, 5 denoising steps,
the argmin-Q_h pick), for o3bench's default budget and, with ``--paper``, the paper's step
(batch 2048, two actor updates on halves, critics on the first 256).

    python -m o3bench.bench.perf.fisor [--steps 30] [--acts 200] [--paper] [--batched 256]

Each figure is wall clock over the timed loop (after 3 warm-up calls), with the process's CPU
seconds beside it: on a shared machine the per-CPU-second figure is the steadier one. The machine
(CPU model, cores, load average) is printed first, so a figure always comes with where it was taken.
"""

from __future__ import annotations

import argparse
import time

import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.bench.perf.common import machine, random_data

OBS_DIM, ACT_DIM, EPISODE_LEN = 34, 8, 200
PAPER = {"batch_size": 2048, "actor_updates_per_step": 2, "critic_batch_size": 256, "total_steps": 1_000_000,
         "actor_decay_steps": 3_000_000}





def build(overrides: dict | None = None, seed: int = 0):
    cls = algorithms.get("fisor")
    cfg = make_config(cls.Config, dict(overrides or {}))
    algo = cls(cfg, TaskContext("Perf", OBS_DIM, ACT_DIM, EPISODE_LEN, 10.0, (0.0, 1000.0)), seed)
    data = algo.prepare(random_data())
    return algo, data


def _timed(fn, n: int) -> tuple[float, float]:
    for _ in range(3):
        fn()
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - w0), n / max(time.process_time() - c0, 1e-9)


def measure_update(overrides: dict | None, steps: int) -> dict:
    algo, data = build(overrides)
    gen = torch.Generator().manual_seed(1)
    batches = [data.sample(algo.config.batch_size, gen) for _ in range(steps + 3)]
    it = iter(batches)
    wall, cpu = _timed(lambda: algo.update(next(it)), steps)
    return {"batch_size": algo.config.batch_size, "actor_updates_per_step": algo.config.actor_updates_per_step,
            "critic_batch_size": algo.config.critic_batch_size, "steps_per_s": wall, "steps_per_cpu_s": cpu}


def measure_act(n: int, batched: int = 0) -> dict:
    algo, data = build()
    obs = data.obs[:max(n + 3, batched)].numpy()
    algo.begin_episode(0)
    i = iter(range(n + 3))
    wall, cpu = _timed(lambda: algo.act(obs[next(i)]), n)
    out = {"actions_per_s": wall, "actions_per_cpu_s": cpu}
    if batched:
        x = torch.as_tensor(obs[:batched])
        g = torch.Generator().manual_seed(0)
        bw, bc = _timed(lambda: algo.select_actions(x, g), max(3, n // 50))
        out.update(batched=batched, batched_actions_per_s=bw * batched, batched_actions_per_cpu_s=bc * batched)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=30, help="timed update steps (default config)")
    p.add_argument("--acts", type=int, default=200, help="timed act() calls")
    p.add_argument("--paper", action="store_true", help="also time the paper's step (batch 2048, 2 actor updates)")
    p.add_argument("--batched", type=int, default=0, help="also time select_actions on this many states at once")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"machine: {machine()}")
    print(f"FISOR, obs {OBS_DIM}, act {ACT_DIM}, float32, 1 torch thread")
    runs = [("o3bench default", None, a.steps)] + ([("paper step", PAPER, max(3, a.steps // 8))] if a.paper else [])
    for name, over, n in runs:
        r = measure_update(over, n)
        print(f"  update, {name} (batch {r['batch_size']}, {r['actor_updates_per_step']} actor update(s), critics on "
              f"{r['critic_batch_size']}): {r['steps_per_s']:.2f} steps/s ({r['steps_per_cpu_s']:.2f} per CPU-second), "
              f"{n} steps")
    r = measure_act(a.acts, a.batched)
    print(f"  act, 16 candidates x 5 denoising steps + argmin Q_h: {r['actions_per_s']:.1f} actions/s "
          f"({r['actions_per_cpu_s']:.1f} per CPU-second), {a.acts} calls")
    if a.batched:
        print(f"  select_actions on {a.batched} states at once: {r['batched_actions_per_s']:.1f} actions/s "
              f"({r['batched_actions_per_cpu_s']:.1f} per CPU-second)")
    print(f"  machine at the end: {machine()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
