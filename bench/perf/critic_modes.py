"""Gradient steps per second of O3SRL's oracle with one shaped critic against separate reward and
cost critics, side by side in one process (alternating blocks, so machine load hits both alike).

    python -m o3bench.bench.perf.critic_modes [--oracle td3bc] [--blocks 12] [--block-steps 50]
"""

from __future__ import annotations

import argparse
import time

import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.bench.perf import common as perf_common



def random_data(n: int = 4096, obs_dim: int = 8, act_dim: int = 2, seed: int = 0) -> TransitionData:
    """BallCircle's shapes (obs 8, act 2); the values do not matter for speed."""
    return perf_common.random_data(n, obs_dim, act_dim, 200, seed)


def measure(oracle: str = "td3bc", blocks: int = 12, block_steps: int = 50) -> dict[str, float]:
    torch.set_num_threads(1)
    cls = algorithms.get("o3srl")
    data = random_data()
    runs = {}
    for mode in ("single", "separate"):
        cfg = make_config(cls.Config, {"total_steps": 10**6, "critic_mode": mode, "oracle": oracle})
        algo = cls(cfg, TaskContext("BallCircle-shaped", 8, 2, 200, 5.0), 0)
        algo.prepare(data)
        runs[mode] = algo
    gen = torch.Generator().manual_seed(0)
    seconds = dict.fromkeys(runs, 0.0)
    for _ in range(blocks):
        for mode, algo in runs.items():
            batches = [data.sample(algo.config.batch_size, gen) for _ in range(block_steps)]
            t0 = time.perf_counter()
            for batch in batches:
                algo.update(batch)
            seconds[mode] += time.perf_counter() - t0
    rates = {mode: blocks * block_steps / s for mode, s in seconds.items()}
    rates["ratio_separate_to_single"] = rates["separate"] / rates["single"]
    return rates


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--oracle", default="td3bc", choices=("td3bc", "iql"))
    p.add_argument("--blocks", type=int, default=12)
    p.add_argument("--block-steps", type=int, default=50)
    args = p.parse_args(argv)
    r = measure(args.oracle, args.blocks, args.block_steps)
    print(f"{args.oracle}: single {r['single']:.0f} steps/s, separate {r['separate']:.0f} steps/s, "
          f"ratio {r['ratio_separate_to_single']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
