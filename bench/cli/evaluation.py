"""`o3bench eval`: re-evaluate a stored cell's final policy, or record it as a GIF."""

from __future__ import annotations

import json
from pathlib import Path

from o3bench.bench.cli.common import DEFAULT_STORE, EVAL_BATCH, UsageError, checkpoint_dir_for, output_path


def cmd_eval(args) -> int:
    from o3bench.bench.replay import load_trained, record_video
    from o3bench.bench.store import Store

    if not Path(args.store).exists():
        raise UsageError(f"no store at {args.store}; run `o3bench run` first or pass --store PATH")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.video and Path(args.video).suffix.lower() != ".gif":
        raise UsageError(f"--video {args.video}: the video is an animated GIF; pass a path ending in .gif")
    if args.video:
        output_path("--video", args.video)
    if args.eval_batch < 1:
        raise UsageError(f"--eval-batch must be >= 1, got {args.eval_batch}")
    with Store(args.store, readonly=True) as store:  # a replay never writes the store
        records = store.records()
    chosen = [r for r in records if r["task"] == args.task and args.algorithm in (r.get("label"), r["algorithm"])
              and (args.cost_limit is None or float(r["cost_limit"]) == args.cost_limit)
              and (args.seed is None or int(r["seed"]) == args.seed)]
    if any(r.get("label") == args.algorithm for r in chosen):  # "o3srl" is not also "o3srl@bf16"
        chosen = [r for r in chosen if r.get("label") == args.algorithm]
    if not chosen:
        raise UsageError(f"no finished cell of {args.algorithm} on {args.task} matches in {args.store}")
    if len(chosen) > 1:
        options = ", ".join(sorted({f"k={r['cost_limit']:g} seed={r['seed']}" for r in chosen}))
        raise UsageError(f"{len(chosen)} cells match; pick one with --cost-limit and --seed ({options})")
    record = chosen[0]
    algo, cell = load_trained(record, checkpoint_dir_for(args, Path(args.store)))
    if args.video:
        out = record_video(algo, cell, args.video, episodes=args.episodes)
        print(f"wrote {out['path']} ({out['frames']} frames); returns {out['returns']}, costs {out['costs']}")
        return 0
    from o3bench.bench.evaluate import evaluate

    ev = evaluate(algo, cell.task, float(cell.cost_limit), args.episodes, cell.seed, args.eval_batch)
    print(json.dumps({k: ev[k] for k in ("mean_return", "mean_cost", "normalized_reward", "normalized_cost",
                                         "safe", "episodes")}, indent=1))
    return 0


def add_parser(sub) -> None:
    ev = sub.add_parser("eval", help="re-evaluate a stored cell's final policy; --video records a GIF")
    ev.add_argument("--store", default=str(DEFAULT_STORE))
    ev.add_argument("--task", required=True)
    ev.add_argument("--algorithm", required=True, help="algorithm or suite variant name")
    ev.add_argument("--cost-limit", type=float)
    ev.add_argument("--seed", type=int)
    ev.add_argument("--episodes", type=int, default=1)
    ev.add_argument("--video", help="write the episodes as an animated GIF to this path")
    ev.add_argument("--checkpoint-dir", metavar="DIR", help="where the run kept its checkpoints (default: checkpoints/ "
                    "beside the store)")
    ev.add_argument("--eval-batch", type=int, default=EVAL_BATCH, metavar="N",
                    help=f"episodes stepped together (default {EVAL_BATCH}; 1: one at a time)")
    ev.set_defaults(func=cmd_eval)
