"""Gradient steps per second of o3bench's CCAC at obs 34, act 8, batch 512 and the published network
sizes (actor and critics 2 x 256, 4 + 4 critic heads, CVAE 512 / latent 64, classifier and multiplier
nets 2 x 512), one torch thread, float32.

    python -m o3bench.bench.perf.ccac [--blocks 5] [--block-steps 10] [--threads 1]

Two phases are timed, each after a few untimed steps: the warm-up step (CVAE and classifier only)
and the joint step (everything). Each prints its rate over the summed wall-clock time of its blocks,
the median block rate and the steps per CPU-second of the process (the steadier figure on a shared
machine). No OSRL side: CCAC is not in osrl-lib 0.1.0 (it ships with the CCAC repository's modified
OSRL).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.bench.perf.common import cpu_model, random_data

OBS_DIM, ACT_DIM, BATCH, EPISODE_LEN = 34, 8, 512, 200





def measure(phase: str, blocks: int, block_steps: int, untimed: int = 3) -> dict:
    cls = algorithms.get("ccac")
    # warm-up phase: a run that never leaves its warm-up; joint: one without warm-up.
    frac = 0.99 if phase == "warmup" else 0.0
    cfg = make_config(cls.Config, {"total_steps": 100_000, "warmup_fraction": frac})
    algo = cls(cfg, TaskContext("Perf", OBS_DIM, ACT_DIM, EPISODE_LEN, 10.0), 0)
    data = algo.prepare(random_data())
    gen = torch.Generator().manual_seed(1)
    for _ in range(untimed):
        algo.update(data.sample(BATCH, gen))
    rates, wall, cpu = [], 0.0, 0.0
    for _ in range(blocks):
        batches = [data.sample(BATCH, gen) for _ in range(block_steps)]
        t0, c0 = time.perf_counter(), time.process_time()
        for b in batches:
            algo.update(b)
        dt = time.perf_counter() - t0
        cpu += time.process_time() - c0
        wall += dt
        rates.append(block_steps / dt)
    n = blocks * block_steps
    return {"steps_per_s": n / wall, "median_block_steps_per_s": statistics.median(rates), "steps_per_cpu_s": n / cpu}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--blocks", type=int, default=5)
    ap.add_argument("--block-steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; "
          f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    print(f"CCAC step, obs {OBS_DIM}, act {ACT_DIM}, batch {BATCH}, float32, {a.blocks} blocks of {a.block_steps} steps")
    for phase in ("warmup", "joint"):
        r = measure(phase, a.blocks, a.block_steps)
        print(f"  {phase:7s} {r['steps_per_s']:7.2f} steps/s (median block {r['median_block_steps_per_s']:.2f}; "
              f"{r['steps_per_cpu_s']:.2f} per CPU-second)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
