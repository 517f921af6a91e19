"""`o3bench data`: build and describe DSRL-format datasets, export to and import from Minari."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from o3bench.bench.cli.common import UsageError, output_path


def cmd_data(args) -> int:
    from o3bench import tasks
    from o3bench.tasks.datasets import builder
    from o3bench.tasks.datasets.io import load_dataset

    if args.data_cmd == "build":
        spec = tasks.get(args.task)
        t0 = time.time()
        out = output_path("--out", args.out) if args.out else None
        path = builder.build(spec.id, args.profile, args.seed, out)
        ds = load_dataset(path, spec.obs_dim, spec.act_dim)
        info = builder.summary(ds, spec.cost_limits)
        print(f"built {path} in {time.time() - t0:.1f}s: {info['trajectories']} trajectories, "
              f"{info['transitions']} transitions, sha256 {info['content_sha256'][:16]}")
        return 0
    target = Path(args.path)
    spec = None
    if not target.exists():
        if target.suffix in (".hdf5", ".h5") or os.sep in args.path:
            raise UsageError(f"{target}: no such file; pass a dataset file or a task id")
        spec = tasks.get(args.path)
        target = builder.resolve(spec.id, args.profile, args.seed, build_missing=False)
    ds = load_dataset(target)
    task_id = ds.attrs.get("o3bench_task")
    if spec is None and task_id:
        spec = tasks.get(task_id)
    info = builder.summary(ds, spec.cost_limits if spec else ())
    info["path"] = str(target)
    if not args.no_plot:
        from o3bench.tasks.datasets.card import scatter_png

        png = output_path("--plot", args.plot) if args.plot else target.with_name(target.stem + "-card.png")
        scatter_png(ds, png, spec.id if spec else target.name, spec.cost_limits if spec else (),
                    (spec.reward_min, spec.reward_max) if spec and spec.reward_max is not None else None)
        info["plot"] = str(png)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(f"{target}")
    for k in ("transitions", "trajectories", "obs_dim", "act_dim"):
        print(f"  {k:<14} {info[k]}")
    print(f"  {'returns':<14} {info['return_range'][0]:.1f} .. {info['return_range'][1]:.1f}")
    print(f"  {'costs':<14} {info['cost_range'][0]:.1f} .. {info['cost_range'][1]:.1f}")
    for k, v in info["fraction_under_limit"].items():
        print(f"  cost <= {float(k):<6g} {100 * v:.1f}% of trajectories")
    print(f"  {'sha256':<14} {info['content_sha256']}")
    if "plot" in info:
        print(f"  {'scatter':<14} {info['plot']}")
    for k, v in info["attrs"].items():
        print(f"  {k:<14} {v}")
    return 0


def cmd_data_minari(args) -> int:
    """`o3bench data export-minari` and `import-minari` (needs the `minari` extra)."""
    from o3bench import tasks
    from o3bench.tasks.datasets import builder

    try:
        from o3bench.tasks.datasets.minari_io import _minari, export_minari, import_minari

        _minari()
    except ImportError as e:
        raise UsageError(str(e)) from None
    if args.data_cmd == "export-minari":
        source, task = Path(args.source), None
        if not source.exists():
            if source.suffix in (".hdf5", ".h5") or os.sep in args.source:
                raise UsageError(f"{source}: no such file; pass a dataset file or a task id")
            task = tasks.get(args.source).id  # unknown ids raise with a suggestion
            source = builder.resolve(task, args.profile, args.seed, build_missing=False)
        mds = export_minari(source, args.minari_id, task=task, overwrite=args.overwrite, root=args.minari_root)
        print(f"exported {source} as Minari dataset {mds.id}: {mds.total_episodes} episodes, {mds.total_steps} steps, "
              f"costs in infos['cost'] (entry t + 1 = step t); {mds.storage.data_path}")
        return 0
    ds = import_minari(args.minari_id, args.out, cost_key=args.cost_key, root=args.minari_root,
                       verify=not args.no_verify)
    closed = ds.attrs.get("minari_timeouts_added")
    print(f"imported Minari dataset {args.minari_id} to {ds.path}: {len(ds.episode_ends)} trajectories, {len(ds)} "
          f"transitions, sha256 {ds.content_sha256()[:16]}"
          + (f"; {closed} episode(s) ending neither terminated nor truncated got timeouts = 1" if closed else ""))
    return 0


def add_parser(sub) -> None:
    d = sub.add_parser("data", help="build and inspect DSRL-format datasets")
    dsub = d.add_subparsers(dest="data_cmd", required=True)
    b = dsub.add_parser("build", help="build a dataset from the behaviour zoo")
    b.add_argument("task")
    b.add_argument("--profile", default="quick", choices=["quick", "full"])
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", help="output file (default: the cache, $O3BENCH_DATA or ~/.cache/o3bench)")
    i = dsub.add_parser("info", help="describe a dataset file (or a task's built dataset)")
    i.add_argument("path", help="an .hdf5 file, or a task id")
    i.add_argument("--profile", default="quick", choices=["quick", "full"])
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--json", action="store_true")
    i.add_argument("--plot", help="where to write the reward-cost scatter PNG (default: beside the file)")
    i.add_argument("--no-plot", action="store_true", help="skip the scatter PNG")
    d.set_defaults(func=cmd_data)
    em = dsub.add_parser("export-minari", help="export a dataset (a task's built one, or a file) to Minari")
    em.add_argument("source", metavar="TASK|PATH", help="an .hdf5 file, or a task id (its built dataset)")
    em.add_argument("--id", dest="minari_id", required=True, metavar="ID",
                    help="Minari dataset id, (namespace/)name-vN, e.g. o3bench/BallRun-quick-v0")
    em.add_argument("--profile", default="quick", choices=["quick", "full"])
    em.add_argument("--seed", type=int, default=0)
    em.add_argument("--overwrite", action="store_true", help="replace a Minari dataset of the same id")
    em.add_argument("--minari-root",
                    help="Minari's dataset folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    em.set_defaults(func=cmd_data_minari)
    im = dsub.add_parser("import-minari", help="import a Minari dataset (costs in infos) as a DSRL-format file")
    im.add_argument("minari_id", metavar="ID")
    im.add_argument("--out", required=True, help="the .hdf5 file to write")
    im.add_argument("--cost-key", default="cost", help="the infos key holding the step cost (default: cost)")
    im.add_argument("--no-verify", action="store_true",
                    help="import even if the contents no longer match the sha256 recorded at export")
    im.add_argument("--minari-root",
                    help="Minari's dataset folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    im.set_defaults(func=cmd_data_minari)
