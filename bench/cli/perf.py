"""`o3bench perf`: every update against plain PyTorch loops, side by side in one run."""

from __future__ import annotations

import json
from pathlib import Path

from o3bench.bench.cli.common import UsageError, split_list


def cmd_perf(args) -> int:
    from o3bench import algorithms
    from o3bench.bench.perf import suite as perf

    names = split_list(args.algorithms) or algorithms.names()
    for n in names:
        algorithms.get(n)  # unknown names raise with a suggestion
    try:
        obs_dim, act_dim = (int(x) for x in args.shape.lower().split("x"))
    except ValueError:
        raise UsageError(f"--shape {args.shape!r}: expected OBSxACT, e.g. 8x2 (BallCircle) or 34x8") from None
    sections = tuple(split_list(args.sections))
    unknown = sorted(set(sections) - {"updates", "peers", "env", "data", "gemm", "kernels"})
    if unknown:
        raise UsageError(f"--sections: unknown section {unknown[0]!r}; choose from updates, peers, env, data, gemm, "
                         "kernels")
    if args.blocks < 1 or not args.block_seconds > 0 or min(obs_dim, act_dim) < 1:
        raise UsageError("--blocks, --block-seconds and the --shape sizes must be positive")
    from o3bench.bench.devices import DeviceUnavailable, resolve_device

    try:
        device = resolve_device(args.device, names)
    except DeviceUnavailable as e:
        raise UsageError(str(e)) from None
    result = perf.run(names, (obs_dim, act_dim), args.blocks, args.block_seconds, sections, args.task,
                      args.d3rlpy_site, args.bf16, device)
    print(perf.render(result), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def add_parser(sub) -> None:
    pf = sub.add_parser("perf", help="gradient steps/s of every algorithm against plain PyTorch loops, evaluation "
                        "against raw env stepping, dataset rollouts: side by side in one run")
    pf.add_argument("--algorithms", help="comma-separated algorithm names (default: every registered one)")
    pf.add_argument("--shape", default="8x2", help="observation x action sizes of the random batches (default 8x2, "
                    "BallCircle's)")
    pf.add_argument("--blocks", type=int, default=5, help="alternating rounds over the entries (default 5)")
    pf.add_argument("--block-seconds", type=float, default=0.5, help="about how long each entry runs per round")
    pf.add_argument("--sections", default="updates,peers,env,data,gemm",
                    help="which of updates, peers (TD3+BC against d3rlpy's, 3 seeds stacked against 3 separate), "
                    "env, data, gemm (one critic-ensemble layer in float32 and bf16), kernels (each update under "
                    "torch.profiler: the share of a step in matrix products; not in the default) to measure")
    pf.add_argument("--d3rlpy-site", metavar="DIR", help="a folder holding d3rlpy (it pins an older gymnasium, so it "
                    "lives apart from the venv; default $D3RLPY_SITE, else an installed d3rlpy, else the peers section "
                    "says it is missing): bench/perf/peers.py")
    pf.add_argument("--task", default="BallCircle", help="the task of the env and data sections")
    pf.add_argument("--bf16", action="store_true", help="also time every algorithm's update under bf16 autocast "
                    "(NAME@bf16), against the float32 reference and its own float32 update")
    pf.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"),
                    help="where the updates section runs, the reference loops with it (default cpu); on cuda its "
                    "ratios divide wall-clock rates; the other sections time CPU work")
    pf.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    pf.set_defaults(func=cmd_perf)
