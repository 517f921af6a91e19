"""`o3bench tasks`, `o3bench algorithms` and `o3bench new-algorithm`: the registries, and a new plugin."""

from __future__ import annotations

import json
import sys


def cmd_tasks(args) -> int:
    from o3bench import tasks

    specs = tasks.all_specs()
    if args.json:
        print(json.dumps([s.to_dict() for s in specs], indent=1))
        return 0
    print(f"{'task':<20} {'suite':<9} {'runnable':<9} {'T':>5} {'obs':>4} {'act':>4} {'R_min':>9} {'R_max':>9} "
          f"{'C_max':>6}  cost limits")
    for s in specs:
        fmt = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
        print(f"{s.id:<20} {s.suite:<9} {'yes' if s.runnable else 'no':<9} {s.episode_len:>5} {s.obs_dim:>4} "
              f"{s.act_dim:>4} {fmt(s.reward_min):>9} {fmt(s.reward_max):>9} {fmt(s.cost_max):>6}  "
              f"{','.join(f'{k:g}' for k in s.cost_limits)}")
    return 0


def cmd_algorithms(args) -> int:
    from o3bench import algorithms

    broken = algorithms.broken()
    if args.json:
        print(json.dumps([{"name": n, "description": algorithms.description(n), "builtin": n in algorithms.BUILTINS,
                           "options": algorithms.config_help(algorithms.get(n).Config),
                           "task_defaults": algorithms.get(n).task_defaults} for n in algorithms.names()]
                         + [{"name": n, "broken": reason} for n, reason in sorted(broken.items())],
                         indent=1, default=str))
        return 0
    for n in algorithms.names():
        print(f"{n:<10} {algorithms.description(n)}{'' if n in algorithms.BUILTINS else '  (plugin)'}")
    for reason in broken.values():
        print(f"o3bench: broken {reason}", file=sys.stderr)
    return 0


def add_tasks_parser(sub) -> None:
    t = sub.add_parser("tasks", help="list the task registry")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_tasks)


def add_algorithms_parser(sub) -> None:
    a = sub.add_parser("algorithms", help="list the algorithms and their options")
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_algorithms)


def cmd_new_algorithm(args) -> int:
    from o3bench.bench.scaffold import new_algorithm

    root = new_algorithm(args.name, args.dir)
    print(f"o3bench: wrote the plugin package {root} (algorithm {args.name!r}); install it with "
          f"`pip install -e {root}`, then `o3bench run --suite quick --algorithms {args.name}`")
    return 0


def add_new_algorithm_parser(sub) -> None:
    n = sub.add_parser("new-algorithm", help="write a minimal working algorithm plugin package (entry point, "
                                             "algorithm file, contract test)")
    n.add_argument("name", help="the algorithm's registry name, e.g. my_method")
    n.add_argument("--dir", help="the folder to write (default ./o3bench-NAME); must be new or empty")
    n.set_defaults(func=cmd_new_algorithm)
