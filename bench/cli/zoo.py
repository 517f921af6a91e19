"""`o3bench zoo`: train, stop, finish and inspect the behaviour-policy zoo's members."""

from __future__ import annotations

from o3bench.bench.cli.common import output_path


def cmd_zoo(args) -> int:
    from o3bench import tasks
    from o3bench.tasks import zoo

    spec = tasks.get(args.task)
    out = output_path("--out", args.out, is_dir=True) if args.out else zoo.ZOO_DIR
    if args.zoo_cmd == "status":
        rows = zoo.member_status(spec.id, out)
        if not rows:
            print(f"{spec.id} has no zoo members in {out / spec.id}; `o3bench zoo train {spec.id}` starts one")
            return 0
        print(f"{spec.id} zoo ({out / spec.id}):")
        for r in rows:
            if r["complete"]:
                state = "complete"
            elif r["training"]:
                state = "training now"
            elif r["resumable"]:
                state = "resumable" + (", replay buffer kept" if r["replay_kept"] else "")
            else:
                state = "started, no resume state yet"
            last = "" if r["mean_return"] is None else f"; last return {r['mean_return']:.1f}, cost {r['mean_cost']:.1f} (max {r['max_cost']:.1f})"
            fork = f" (forked from s{r['forked_from']['seed']} at {r['forked_from']['step']:,})" if r["forked_from"] else ""
            print(f"  s{r['seed']} {r['learner'].upper()}{fork}: {r['steps']:,}/{r['total_steps']:,} steps, "
                  f"{r['checkpoints']} checkpoints, {state}{last}")
        return 0
    if args.zoo_cmd == "stop":
        member = zoo.request_stop(spec.id, args.seed, out)
        every = member["schedule"]["checkpoint_every"]
        print(f"zoo {spec.id} s{args.seed} stops at its next checkpoint (one every {every:,} steps), keeping its "
              f"resume state; `o3bench zoo train {spec.id} --seed {args.seed}` resumes it")
        return 0
    if args.zoo_cmd == "finish":
        member = zoo.finish_member(spec.id, args.seed, out)
        print(f"zoo {spec.id} s{args.seed} is complete at step {member['schedule']['total_steps']:,}; its checkpoints "
              f"join the zoo (`o3bench data build {spec.id}` rolls them out)")
        return 0
    limits = tuple(args.cost_limits) if args.cost_limits else None
    recipe = zoo.parse_recipe(args.recipe or [])
    manifest = zoo.train_zoo(spec.id, out, seed=args.seed, total_steps=args.steps, cost_limits=limits, recipe=recipe,
                             fork_from=args.fork_from)
    print(f"zoo {spec.id}: {len(manifest['checkpoints'])} checkpoints in {out / spec.id}")
    return 0


def add_parser(sub) -> None:
    z = sub.add_parser("zoo", help="behaviour-policy zoo")
    zsub = z.add_subparsers(dest="zoo_cmd", required=True)
    zt = zsub.add_parser("train", help="train (or resume) a task's zoo")
    zt.add_argument("task")
    zt.add_argument("--seed", type=int, default=0)
    zt.add_argument("--steps", type=int, help="training steps of this member (default: the task's schedule)")
    zt.add_argument("--cost-limits", type=float, nargs=2, metavar=("START", "END"),
                    help="this member's cost limits instead of DSRL's (e.g. 200 200: a flat, nearly unconstrained member)")
    zt.add_argument("--recipe", action="append", metavar="KEY=VALUE",
                    help="override one recipe key for this member (repeatable), e.g. batch_size=256, "
                    "log_std_init=-1.5, gamma=0.99, hidden=256,256, learner=sac (SB3 SAC instead of PPO); "
                    "recorded in the manifest")
    zt.add_argument("--fork-from", type=int, metavar="SEED",
                    help="start this new member from member SEED's resume state (networks, optimizers, multiplier, "
                    "steps) with this call's --recipe/--steps/--cost-limits on top, e.g. recipe forward_bonus=2")
    zt.add_argument("--out", help="zoo directory (default: the package's tasks/zoo)")
    zq = zsub.add_parser("status", help="every member of a task's zoo: learner, steps, last return and cost, complete or resumable")
    zq.add_argument("task")
    zq.add_argument("--out", help="zoo directory (default: the package's tasks/zoo)")
    zs = zsub.add_parser("stop", help="stop a training member at its next checkpoint (a SAC member keeps its replay buffer)")
    zs.add_argument("task")
    zs.add_argument("--seed", type=int, default=0)
    zs.add_argument("--out", help="zoo directory (default: the package's tasks/zoo)")
    zf = zsub.add_parser("finish", help="end a stopped member at its last checkpoint: it becomes complete and joins the zoo")
    zf.add_argument("task")
    zf.add_argument("--seed", type=int, default=0)
    zf.add_argument("--out", help="zoo directory (default: the package's tasks/zoo)")
    z.set_defaults(func=cmd_zoo)
