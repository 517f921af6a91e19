"""Whether ``torch.compile`` pays for O3SRL's default oracle step: the eager step against the same
step compiled by TorchInductor, two learners in one process, timed in alternating blocks after the
compiled one's warm-up (whose seconds are reported apart).

    python -m o3bench.bench.perf.compiled [--shape 8x2] [--blocks 6] [--block-steps 50] [--mode default]

The matrix products, most of a float32 step on the CPU (docs/performance.md, "o3bench perf"), run
the same kernels either way; what compiling can remove is the elementwise work between them and
the Python around it.
"""

from __future__ import annotations

import argparse
import time

import torch

from o3bench import algorithms
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.bench.perf import common


def measure(obs_dim: int = 8, act_dim: int = 2, blocks: int = 6, block_steps: int = 50,
            mode: str = "default") -> dict:
    torch.set_num_threads(1)
    cls = algorithms.get("o3srl")
    data = common.random_data(20_000, obs_dim, act_dim, 200, cost_rate=0.02)

    def learner():
        algo = cls(make_config(cls.Config, {"total_steps": 10**6}), TaskContext("perf", obs_dim, act_dim, 200, 10.0), 0)
        algo.prepare(data)
        return algo

    eager, compiled = learner(), learner()
    steps = {"eager": eager.oracle.update, "compiled": torch.compile(compiled.oracle.update, mode=mode)}
    weights = eager.actor_weights()
    gen = torch.Generator().manual_seed(0)

    def block(name: str, algo, n: int) -> float:
        batches = [data.sample(256, gen) for _ in range(n)]
        signals = [algo.signals(b) for b in batches]
        c0 = time.process_time()
        for b, s in zip(batches, signals):
            steps[name](b, s, weights)
        return time.process_time() - c0

    block("eager", eager, 4)
    t0 = time.perf_counter()
    block("compiled", compiled, 4)  # both update branches (critic only, critic and actor) compile here
    warmup = time.perf_counter() - t0
    cpu = {"eager": 0.0, "compiled": 0.0}
    for _ in range(blocks):
        for name, algo in (("eager", eager), ("compiled", compiled)):
            cpu[name] += block(name, algo, block_steps)
    rates = {k: blocks * block_steps / v for k, v in cpu.items()}
    return {"shape": [obs_dim, act_dim], "mode": mode, "warmup_seconds": warmup, "steps_per_cpu_s": rates,
            "compiled_over_eager": rates["compiled"] / rates["eager"], "torch": torch.__version__,
            "machine": common.machine()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shape", default="8x2", help="observation x action sizes (default 8x2, BallCircle's)")
    ap.add_argument("--blocks", type=int, default=6)
    ap.add_argument("--block-steps", type=int, default=50)
    ap.add_argument("--mode", default="default", help="torch.compile mode (default, reduce-overhead, max-autotune)")
    args = ap.parse_args(argv)
    obs_dim, act_dim = (int(x) for x in args.shape.lower().split("x"))
    r = measure(obs_dim, act_dim, args.blocks, args.block_steps, args.mode)
    print(f"machine: {r['machine']}, 1 thread; O3SRL oracle step, obs {obs_dim} act {act_dim}, "
          f"torch.compile mode {r['mode']}")
    print(f"  compile warm-up {r['warmup_seconds']:.1f} s; eager {r['steps_per_cpu_s']['eager']:.1f}, compiled "
          f"{r['steps_per_cpu_s']['compiled']:.1f} steps per CPU-s: {r['compiled_over_eager']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
