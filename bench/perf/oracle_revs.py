"""Gradient steps per second of O3SRL's oracles at this tree against the same oracles at another git
revision, side by side in one process (alternating blocks, so machine load hits both alike).

The other revision's ``algorithms/o3srl/oracles.py`` is read with ``git show`` and imported under a
private name next to the current one (both use this tree's budget, networks and sampling modules),
so a change to the oracles is timed before and after on one machine in one run:

    python -m o3bench.bench.perf.oracle_revs --rev 8507f63 [--oracle td3bc] [--blocks 10] [--block-steps 50]

Shapes: BallCircle's (obs 8, act 2), 2 x 256 MLPs, batch 256, one thread, separate reward and cost
critics (O3SRL's default) and the single shaped critic.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from o3bench.algorithms.o3srl import oracles as current
from o3bench.bench.perf.critic_modes import random_data

ROOT = Path(__file__).resolve().parents[2]


def oracles_at(rev: str):
    """``algorithms/o3srl/oracles.py`` as it was at ``rev``, imported as a private module."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:algorithms/core/oracles.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "oracles_at_rev.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(f"oracles_at_{rev}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def build(module, oracle: str, mode: str, obs_dim: int, act_dim: int):
    cls = {"td3bc": module.TD3BCOracle, "iql": module.IQLOracle}[oracle]
    critics = ["reward", "cost"] if mode == "separate" else ["shaped"]
    kwargs = dict(time_limits="bootstrap")
    if mode == "separate":
        kwargs.update(target_twin={"cost": "mean"}, read_twin={"cost": "max"})
        if oracle == "td3bc":
            kwargs["bc_critics"] = ("reward",)
    return cls(obs_dim, act_dim, critics, torch.Generator().manual_seed(0), **kwargs)


def measure(rev: str, oracle: str = "td3bc", blocks: int = 10, block_steps: int = 50) -> dict[str, float]:
    torch.set_num_threads(1)
    data = random_data()
    old = oracles_at(rev)
    runs = {(tree, mode): build(module, oracle, mode, 8, 2)
            for mode in ("separate", "single") for tree, module in (("rev", old), ("tree", current))}
    gen = torch.Generator().manual_seed(0)
    seconds = dict.fromkeys(runs, 0.0)
    for _ in range(blocks):
        for key, o in runs.items():
            batches = [data.sample(256, gen) for _ in range(block_steps)]
            weights = {"reward": 1.0, "cost": -0.5} if key[1] == "separate" else {"shaped": 1.0}
            signals = [{"reward": b.rewards, "cost": b.costs} if key[1] == "separate" else {"shaped": b.rewards}
                       for b in batches]
            t0 = time.perf_counter()
            for b, s in zip(batches, signals):
                o.update(b, s, weights)
            seconds[key] += time.perf_counter() - t0
    return {f"{tree}/{mode}": blocks * block_steps / s for (tree, mode), s in seconds.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rev", required=True, help="the git revision to compare against (e.g. a commit before a change)")
    p.add_argument("--oracle", default="td3bc", choices=("td3bc", "iql"))
    p.add_argument("--blocks", type=int, default=10)
    p.add_argument("--block-steps", type=int, default=50)
    args = p.parse_args(argv)
    r = measure(args.rev, args.oracle, args.blocks, args.block_steps)
    print(f"{platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread, "
          f"python {sys.version.split()[0]}")
    for mode in ("separate", "single"):
        print(f"{args.oracle} {mode:8s}: {args.rev} {r[f'rev/{mode}']:.1f} steps/s, this tree "
              f"{r[f'tree/{mode}']:.1f} steps/s, ratio {r[f'tree/{mode}'] / r[f'rev/{mode}']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
