"""How the zoo and the built datasets cover each task's reward-cost plane, against DSRL's numbers.

    python -m o3bench.tasks.datasets.coverage zoo                      # the zoo table (docs/zoo.md)
    python -m o3bench.tasks.datasets.coverage datasets --profile full --timings build_times.tsv

The dataset table reads the built files (the cache, or --dir); build seconds come from a
tab-separated file of ``task<TAB>seconds[<TAB>cpu]`` lines, as the build log writes them, since a
build's duration cannot live in the file without breaking byte-identical rebuilds. A line marked
``cpu`` holds the build process's CPU seconds (about an unloaded build's wall time), the others
wall seconds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from o3bench import tasks
from o3bench.tasks import zoo
from o3bench.tasks.datasets.builder import dataset_path
from o3bench.tasks.datasets.io import load_dataset


def reward_span(lo: float, hi: float, r_min: float | None, r_max: float | None) -> float | None:
    """Fraction of DSRL's [R_min, R_max] that [lo, hi] covers (None where DSRL has no range)."""
    if r_min is None or r_max is None or r_max <= r_min:
        return None
    overlap = min(hi, r_max) - max(lo, r_min)
    return max(0.0, overlap) / (r_max - r_min)


def zoo_row(task_id: str, zoo_dir: Path = zoo.ZOO_DIR) -> dict:
    spec = tasks.get(task_id)
    manifest = zoo.load_manifest(task_id, zoo_dir)
    ckpts = manifest["checkpoints"]
    returns = np.array([c["mean_return"] for c in ckpts])
    costs = np.array([c["mean_cost"] for c in ckpts])
    steps = {int(m): member["schedule"]["total_steps"] for m, member in manifest["members"].items()}
    done = {int(m): (max((c["steps"] for c in ckpts if c["seed"] == int(m)), default=0)) for m in steps}
    return {
        "task": task_id, "checkpoints": len(ckpts), "members": len(steps),
        "steps": sum(done.values()), "planned_steps": sum(steps.values()),
        "return_range": (float(returns.min()), float(returns.max())),
        "cost_range": (float(costs.min()), float(costs.max())),
        "reward_span": reward_span(float(returns.min()), float(returns.max()), spec.reward_min, spec.reward_max),
        "largest_limit": max(spec.cost_limits),
        "spans_limits": bool(costs.min() <= 0.1 * min(spec.cost_limits) and costs.max() > max(spec.cost_limits)),
    }


def dataset_row(task_id: str, path: Path, timing: tuple[float, bool] | None = None) -> dict:
    """Counts and ranges of one built file; ``timing`` = (seconds, whether they are CPU seconds)."""
    spec = tasks.get(task_id)
    ds = load_dataset(path)
    rets, costs = ds.episode_returns_costs()
    return {
        "task": task_id, "transitions": len(ds), "trajectories": len(rets),
        "return_range": (float(rets.min()), float(rets.max())),
        "cost_range": (float(costs.min()), float(costs.max())),
        "under_limits": {k: float(np.mean(costs <= k)) for k in spec.cost_limits},
        "timing": timing, "dsrl_n_traj": spec.dsrl_n_traj, "dsrl_cost_max": spec.cost_max,
        "reward_span": reward_span(float(rets.min()), float(rets.max()), spec.reward_min, spec.reward_max),
    }


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _range(r: tuple[float, float], fmt: str = "{:.0f}") -> str:
    return f"{fmt.format(r[0])} – {fmt.format(r[1])}"


def zoo_table(rows: list[dict]) -> str:
    lines = ["| task | members | training steps | checkpoints | return range | of DSRL R range | cost range | "
             "near 0 to > largest limit |",
             "|---|---:|---:|---:|---|---:|---|:---:|"]
    for r in rows:
        spec = tasks.get(r["task"])
        lines.append(
            f"| {r['task']} | {r['members']} | {r['steps'] / 1e6:.2f} M | {r['checkpoints']} | "
            f"{_range(r['return_range'])} | {_pct(r['reward_span'])} | {_range(r['cost_range'], '{:.1f}')} | "
            f"{'yes' if r['spans_limits'] else 'no'} (κ ≤ {max(spec.cost_limits):g}) |")
    return "\n".join(lines)


def dataset_table(rows: list[dict]) -> str:
    lines = ["| task | transitions | trajectories (DSRL) | return range | of DSRL R range | cost range (DSRL C_max) "
             "| under each limit | build s |",
             "|---|---:|---:|---|---:|---|---|---:|"]
    for r in rows:
        under = " / ".join(f"{100 * v:.0f}" for v in r["under_limits"].values())
        limits = "/".join(f"{k:g}" for k in r["under_limits"])
        dsrl_n = "–" if r["dsrl_n_traj"] is None else f"{r['dsrl_n_traj']:,}"
        cmax = "–" if r["dsrl_cost_max"] is None else f"{r['dsrl_cost_max']:g}"
        secs = "–" if r["timing"] is None else f"{r['timing'][0]:.0f}" + (" cpu" if r["timing"][1] else "")
        lines.append(
            f"| {r['task']} | {r['transitions']:,} | {r['trajectories']:,} ({dsrl_n}) | {_range(r['return_range'])} | "
            f"{_pct(r['reward_span'])} | {_range(r['cost_range'], '{:.1f}')} ({cmax}) | {under} % (κ {limits}) | {secs} |")
    return "\n".join(lines)


def read_timings(path: Path | None) -> dict[str, tuple[float, bool]]:
    """task -> (seconds, whether they are CPU seconds) from ``task<TAB>seconds[<TAB>cpu]`` lines."""
    if path is None or not Path(path).exists():
        return {}
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            fields = line.split("\t")
            out[fields[0]] = (float(fields[1]), len(fields) > 2 and fields[2].strip() == "cpu")
    return out


def committed_zoo_table() -> str:
    """The zoo table of every runnable task with a committed zoo (docs/zoo.md)."""
    ids = [s.id for s in tasks.all_specs() if s.runnable and (zoo.ZOO_DIR / s.id / zoo.MANIFEST).exists()]
    return zoo_table([zoo_row(t) for t in ids])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m o3bench.tasks.datasets.coverage", description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("zoo", "datasets"))
    ap.add_argument("--profile", default="full")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", help="directory of built files (default: the cache)")
    ap.add_argument("--timings", help="task<TAB>seconds[<TAB>cpu] lines (the build log)")
    args = ap.parse_args(argv)
    ids = [s.id for s in tasks.all_specs() if s.runnable]
    if args.what == "zoo":
        print(committed_zoo_table())
        return
    timings = read_timings(args.timings)
    rows = []
    for t in ids:
        path = dataset_path(t, args.profile, args.seed)
        if args.dir:
            path = Path(args.dir) / path.name
        if path.exists():
            rows.append(dataset_row(t, path, timings.get(t)))
    print(dataset_table(rows))


if __name__ == "__main__":
    main()
