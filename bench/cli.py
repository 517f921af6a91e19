"""The o3bench command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import tomllib
from contextlib import contextmanager
from pathlib import Path

DEFAULT_STORE = Path("runs") / "o3bench.sqlite"
EVAL_BATCH = 1  # bench.evaluate.EVAL_BATCH (not imported here: the parser stays free of torch)


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


def _split(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise UsageError(f"empty list {text!r}")
    return items


def _numbers(text: str | None, kind, what: str) -> list | None:
    items = _split(text)
    if items is None:
        return None
    out = []
    for t in items:
        try:
            v = kind(t)
        except ValueError:
            raise UsageError(f"{what}: {t!r} is not a number") from None
        out.append(v)
    return out


def _output_path(option: str, text: str, is_dir: bool = False) -> Path:
    """A path this command will write: refused now, by option, if a folder stands where the file
    goes or a file where a folder goes (else the command would fail after its work, on a traceback)."""
    path = Path(text)
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"{option} {text}: {parent} is a file, not a folder; pass a path in a folder")
    if path.exists() and path.is_dir() != is_dir:
        raise UsageError(f"{option} {text}: " + ("a file stands there; pass a folder" if is_dir else
                                                  "a folder stands there; pass a file path"))
    return path


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _dataset_sources(text: str) -> str | dict[str, str]:
    """'quick' | 'dsrl' | PATH for every task, or TASK=SOURCE,TASK=SOURCE per task."""
    from o3bench import tasks

    if "=" not in text:
        return text
    out = {}
    for item in _split(text):
        task, sep, src = item.partition("=")
        if not sep or not src:
            raise UsageError(f"--dataset {item!r}: expected TASK=SOURCE")
        out[tasks.get(task).id] = src  # a task typo raises with the closest name
    return out


def _overrides(pairs: list[str]) -> dict[str, dict]:
    """--set o3srl.num_arms=10 -> {"o3srl": {"num_arms": 10}}; --set total_steps=5 applies to all."""
    out: dict[str, dict] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise UsageError(f"--set {pair!r}: expected ALGORITHM.OPTION=VALUE or OPTION=VALUE")
        key, value = pair.split("=", 1)
        algo, _, opt = key.rpartition(".")
        out.setdefault(algo or "*", {})[opt] = _parse_value(value)
    return out


def build_cells(args) -> list:
    from o3bench import algorithms
    from o3bench import tasks
    from o3bench.bench import suites
    from o3bench.bench.cell import Cell

    suite = suites.load(args.suite)
    task_ids = _split(args.tasks) or suite.tasks
    algo_names = _split(args.algorithms) or suite.algorithms
    limits = _numbers(args.cost_limits, float, "--cost-limits") or suite.cost_limits
    seeds = _numbers(args.seeds, int, "--seeds") or suite.seeds
    episodes = args.episodes if args.episodes is not None else suite.episodes
    for t in task_ids:
        spec = tasks.get(t)  # unknown ids raise with a suggestion
        if not spec.runnable:
            raise UsageError(f"task {spec.id!r} has no native environment yet; see `o3bench tasks` for runnable ones")
    resolved = {}
    for a in algo_names:
        algo, config, variant = suite.resolve(a)
        algorithms.get(algo)  # unknown names raise with a suggestion
        resolved[a] = (algo, config, variant)
    for k in limits:
        if not math.isfinite(k) or k < 0:
            raise UsageError(f"cost limit {k:g} is invalid: cost limits are episode cost budgets, >= 0")
    if episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    if problem := suites.seed_problem(seeds):
        raise UsageError(problem)
    if episodes > suites.MAX_EPISODES:
        raise UsageError(f"--episodes must be <= {suites.MAX_EPISODES}, got {episodes}")
    if len(set(seeds)) != len(seeds) or len(set(limits)) != len(limits):
        raise UsageError("--seeds and --cost-limits must not repeat a value")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    source = _dataset_sources(args.dataset) if args.dataset else suite.dataset
    sets = _overrides(args.set)
    unknown = [a for a in sets if a != "*" and a not in algo_names and a not in {r[0] for r in resolved.values()}]
    if unknown:
        raise UsageError(f"--set names algorithm {unknown[0]!r}, which this run does not include")
    cells = []
    for a in algo_names:
        algo, config, variant = resolved[a]
        config.update(sets.get("*", {}))
        config.update(sets.get(algo, {}))
        config.update(sets.get(a, {}))
        if args.steps is not None:
            config["total_steps"] = args.steps
        for t in task_ids:
            for k in limits:
                for s in seeds:
                    tid = tasks.get(t).id
                    data = source.get(tid, "quick") if isinstance(source, dict) else source
                    cells.append(Cell(algo, tid, float(k), int(s), config, episodes, data, suite.dataset_seed,
                                      suite.name, suite.checkpoint_every, variant, dict(suite.dataset_filters),
                                      metrics_every=suite.metrics_every))
    for c in cells[:: max(1, len(seeds) * len(limits) * len(task_ids))]:
        try:
            c.resolved_config()  # bad options fail now, before anything runs
        except (ValueError, TypeError) as e:
            raise UsageError(str(e)) from None
    return cells


def prepare_datasets(cells: list) -> None:
    """Build missing datasets once, in the driver, before any worker needs them, and refuse what no
    cell could train on (a malformed file, a file of another task, filters that fit no data) now,
    instead of storing a failed row per cell."""
    from o3bench import tasks
    from o3bench.tasks.datasets import filters
    from o3bench.tasks.datasets.builder import resolve
    from o3bench.tasks.datasets.io import load_dataset

    for task, source, seed in sorted({(c.task, c.dataset, c.dataset_seed) for c in cells}):
        t0 = time.time()
        path = resolve(task, source, seed)
        if time.time() - t0 > 0.5:
            print(f"o3bench run: built dataset {path} ({time.time() - t0:.0f}s)", file=sys.stderr)
        spec = tasks.get(task)
        ds = load_dataset(path, spec.obs_dim, spec.act_dim)
        for options, limit in sorted({(json.dumps(c.dataset_filters, sort_keys=True), c.cost_limit) for c in cells
                                      if (c.task, c.dataset, c.dataset_seed) == (task, source, seed)
                                      and c.dataset_filters}):
            filters.check_options(json.loads(options), task)
            filters.apply(ds, task, json.loads(options), limit)


RAY_ONLY_OPTIONS = ("address", "ray_cpus", "ray_gpus", "ray_max_retries")


def _ray_options(args, workers: int):
    """--backend ray's options (None for the local pool), refused before anything runs: Ray missing
    (with the install hint), a Ray option without --backend ray, a resource out of range."""
    given = [f"--{o.replace('_', '-')}" for o in RAY_ONLY_OPTIONS if getattr(args, o) is not None]
    if args.backend == "local":
        if given:
            raise UsageError(f"{given[0]} is an option of the Ray backend: add --backend ray, or leave it out")
        return None
    from o3bench.bench.ray_backend import RayBackendError, RayOptions, import_ray

    try:
        import_ray()
    except RayBackendError as e:
        raise UsageError(str(e)) from None
    options = RayOptions(address=args.address, cpus=1.0 if args.ray_cpus is None else args.ray_cpus,
                         gpus=0.0 if args.ray_gpus is None else args.ray_gpus,
                         max_retries=2 if args.ray_max_retries is None else args.ray_max_retries, local_cpus=workers)
    if problem := options.problem():
        raise UsageError(problem)
    return options


@contextmanager
def _ray_session(options, checkpoint_dir: Path):
    """Ray joined (or a local instance started), its resources and the shared checkpoint directory
    checked; the instance this run started is shut down after it."""
    from o3bench.bench import ray_backend

    ray, started = ray_backend.connect(options)
    try:
        ray_backend.check_resources(ray, options)
        ray_backend.check_shared_checkpoint_dir(ray, checkpoint_dir)
        yield ray
    finally:
        if started:
            ray.shutdown()


def cmd_run(args) -> int:
    from o3bench.bench.devices import DeviceUnavailable, resolve_device
    from o3bench.bench.runner import pending, run_grid
    from o3bench.bench.store import Store, record_key
    from o3bench.leaderboard.table import render_markdown

    if args.eval_batch < 1:
        raise UsageError(f"--eval-batch must be >= 1, got {args.eval_batch}")
    workers = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    if workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    ray_options = _ray_options(args, workers)
    cells = build_cells(args)
    try:
        device = resolve_device(args.device, {c.algorithm for c in cells})  # refused before anything runs
    except DeviceUnavailable as e:
        raise UsageError(str(e)) from None
    store_path = _output_path("--store", args.store)
    ckpt_dir = _checkpoint_dir(args, store_path)
    if args.dry_run:
        return _dry_run(cells, store_path, workers, probe=not args.no_probe, checkpoint_dir=ckpt_dir)
    t0 = time.time()
    with (_ray_session(ray_options, ckpt_dir) if ray_options else _no_session()) as ray, Store(store_path) as store:
        store.records(status=None)  # a damaged row is refused now, not after the grid
        todo = pending(cells, store)
        prepare_datasets(todo)
        make_pool = None
        if ray_options:
            from o3bench.bench.ray_backend import RayPool, put_datasets

            make_pool = lambda: RayPool(ray, ray_options, ckpt_dir, put_datasets(ray, todo),  # noqa: E731
                                        args.eval_batch, device)
        where = (f"Ray ({ray_options.cpus:g} CPU, {ray_options.gpus:g} GPU per task)" if ray_options
                 else f"{workers} worker(s)")
        print(f"o3bench run: {len(cells)} cells, store {store_path}, {where}", file=sys.stderr)
        summary = run_grid(cells, store, ckpt_dir, workers=workers, eval_batch=args.eval_batch, device=device,
                           make_pool=make_pool)
        # A cell trained earlier under another name (same algorithm and options) is shown under this
        # suite's name for it: the table names what the suite asked for.
        names = {c.key: c.name for c in cells}
        records = [{**r, "label": names[record_key(r)]} for r in store.records(status=None)
                   if record_key(r) in names]
    table = render_markdown(records)
    out = store_path.parent / "leaderboard.md"
    out.write_text(table)
    print(table)
    print(f"o3bench run: {summary['ok']} finished ({summary['trainings']} trained, "
          f"{summary['ok'] - summary['trainings']} only evaluated a trained model), "
          f"{summary['skipped']} already in the store, {summary['failed']} failed, {time.time() - t0:.0f}s; "
          f"table written to {out}", file=sys.stderr)
    return 1 if summary["failed"] else 0


@contextmanager
def _no_session():
    yield None


def _checkpoint_dir(args, store_path: Path) -> Path:
    """--checkpoint-dir, absolute (Ray tasks run elsewhere), or the store's folder's checkpoints/."""
    if args.checkpoint_dir:
        return _output_path("--checkpoint-dir", args.checkpoint_dir, is_dir=True).resolve()
    return (store_path.parent / "checkpoints").resolve()


def _dry_run(cells: list, store_path: Path, workers: int, probe: bool, checkpoint_dir: Path) -> int:
    """List what a run would still do and its estimated CPU time; creates, builds and stores nothing."""
    import tempfile

    from o3bench.bench import estimate
    from o3bench.bench.store import Store

    if store_path.exists():
        with Store(store_path, readonly=True) as store:
            estimates = estimate.estimate(cells, store, checkpoint_dir, probe, log=lambda m: print(m, file=sys.stderr))
    else:  # nothing stored yet: every cell is to run (an empty store in a scratch folder, not at --store)
        with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "empty.sqlite") as store:
            estimates = estimate.estimate(cells, store, checkpoint_dir, probe, log=lambda m: print(m, file=sys.stderr))
    print(f"o3bench run --dry-run: {len(cells)} cells, {len(cells) - len(estimates)} already in {store_path}")
    print(estimate.render(estimates, workers), end="")
    return 0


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
                           "options": algorithms.config_help(algorithms.get(n).Config)} for n in algorithms.names()]
                         + [{"name": n, "broken": reason} for n, reason in sorted(broken.items())],
                         indent=1, default=str))
        return 0
    for n in algorithms.names():
        print(f"{n:<10} {algorithms.description(n)}{'' if n in algorithms.BUILTINS else '  (plugin)'}")
    for reason in broken.values():
        print(f"o3bench: broken {reason}", file=sys.stderr)
    return 0


def cmd_data(args) -> int:
    from o3bench import tasks
    from o3bench.tasks.datasets import builder
    from o3bench.tasks.datasets.io import load_dataset

    if args.data_cmd == "build":
        spec = tasks.get(args.task)
        t0 = time.time()
        out = _output_path("--out", args.out) if args.out else None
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

        png = _output_path("--plot", args.plot) if args.plot else target.with_name(target.stem + "-card.png")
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


def _write_all(records: list[dict], args, bootstrap: dict | None) -> None:
    """``--format all``: every format of every layout, and every figure, into ``--out``."""
    from o3bench.leaderboard.layouts import LAYOUTS
    from o3bench.leaderboard.plots import figures
    from o3bench.leaderboard.render import EXTENSIONS, FORMATS, render

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in FORMATS:
        for layout in (LAYOUTS if fmt != "html" else ("all",)):
            # The aggregates (a bootstrap each time) go where they belong: the page and limit-md.
            with_aggregates = fmt == "html" or (fmt == "md" and layout == "limit")
            text = render(records, fmt, "limit" if fmt == "html" else layout, args.kappa, args.published,
                          bootstrap if with_aggregates else None)
            name = "leaderboard" + ("" if fmt == "html" else f"-{layout}") + f".{EXTENSIONS[fmt]}"
            (out / name).write_text(text)
            written.append(name)
    written += [p.name for p in figures(records, out, bootstrap)]
    print(f"o3bench leaderboard: {len(written)} file(s) in {out}: {', '.join(written)}", file=sys.stderr)


def cmd_leaderboard(args) -> int:
    from o3bench.bench.store import Store
    from o3bench.leaderboard.render import EXTENSIONS, render

    if not Path(args.store).exists():
        raise UsageError(f"no store at {args.store}; run `o3bench run` first or pass --store PATH")
    with Store(args.store, readonly=not args.add) as store:  # only --add writes
        records = store.records(status=None)
        from o3bench.leaderboard import external

        if args.add:
            from o3bench.tasks.spec import SPECS

            try:
                with open(args.add, "rb") as f:
                    raw = f.read(external.MAX_BYTES + 1)  # no more than one byte past the limit is read
                doc = external.add(store.db, raw, set(SPECS), external.store_hashes(records))
            except OSError as e:
                raise UsageError(f"--add {args.add}: {e.strerror or e}") from None
            except external.ExternalResultsError as e:
                raise UsageError(f"--add {args.add}: refused, nothing changed: {e}") from None
            print(f"o3bench leaderboard: added {len(doc['results'])} external result(s) of "
                  f"{doc['provenance']['group']} from {args.add}", file=sys.stderr)
        records += external.store_records(store.db)
    bootstrap = None
    if args.aggregates:
        if args.format not in ("md", "html", "all", "png"):
            raise UsageError("--aggregates adds a Markdown or HTML section and its figures: use it with --format md, "
                             "html, all or png")
        if args.bootstrap_reps < 100:
            raise UsageError(f"--bootstrap-reps must be >= 100, got {args.bootstrap_reps}")
        bootstrap = {"reps": args.bootstrap_reps, "seed": args.bootstrap_seed}
    if args.format in ("all", "png") and not args.out:
        raise UsageError(f"--format {args.format} writes one file per " + ("format and layout" if args.format == "all"
                         else "figure") + ": pass --out DIR")
    text = None
    if args.format == "png":
        from o3bench.leaderboard.plots import figures

        written = [p.name for p in figures(records, args.out, bootstrap)]
        print(f"o3bench leaderboard: {len(written)} figure(s) in {args.out}: {', '.join(written) or 'none'}",
              file=sys.stderr)
    elif args.format == "all":
        _write_all(records, args, bootstrap)
    else:
        text = render(records, args.format, args.layout, args.kappa, args.published, bootstrap)
        if args.out:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / f"leaderboard.{EXTENSIONS[args.format]}").write_text(text)
    if args.plots:
        from o3bench.leaderboard.plots import all_plots

        plot_dir = Path(args.out or Path(args.store).parent) / "plots"
        written = all_plots(records, plot_dir)
        print(f"o3bench leaderboard: {len(written)} plot(s) in {plot_dir}", file=sys.stderr)
    if args.sweep_plot:
        from o3bench.leaderboard.plots import budget_sweep

        try:
            png = budget_sweep(records, args.sweep_plot, tasks=_split(args.sweep_tasks),
                               labels=_split(args.sweep_algorithms))
        except ValueError as e:
            raise UsageError(str(e)) from None
        print(f"o3bench leaderboard: budget sweep plot {png}", file=sys.stderr)
    if text is not None and not (args.format == "html" and args.out):
        print(text, end="" if text.endswith("\n") else "\n")
    return 0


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
        _output_path("--video", args.video)
    if args.eval_batch < 1:
        raise UsageError(f"--eval-batch must be >= 1, got {args.eval_batch}")
    with Store(args.store) as store:
        records = store.records()
    chosen = [r for r in records if r["task"] == args.task and args.algorithm in (r.get("label"), r["algorithm"])
              and (args.cost_limit is None or float(r["cost_limit"]) == args.cost_limit)
              and (args.seed is None or int(r["seed"]) == args.seed)]
    if not chosen:
        raise UsageError(f"no finished cell of {args.algorithm} on {args.task} matches in {args.store}")
    if len(chosen) > 1:
        options = ", ".join(sorted({f"k={r['cost_limit']:g} seed={r['seed']}" for r in chosen}))
        raise UsageError(f"{len(chosen)} cells match; pick one with --cost-limit and --seed ({options})")
    record = chosen[0]
    algo, cell = load_trained(record, _checkpoint_dir(args, Path(args.store)))
    if args.video:
        out = record_video(algo, cell, args.video, episodes=args.episodes)
        print(f"wrote {out['path']} ({out['frames']} frames); returns {out['returns']}, costs {out['costs']}")
        return 0
    from o3bench.bench.evaluate import evaluate

    ev = evaluate(algo, cell.task, float(cell.cost_limit), args.episodes, cell.seed, args.eval_batch)
    print(json.dumps({k: ev[k] for k in ("mean_return", "mean_cost", "normalized_reward", "normalized_cost",
                                         "safe", "episodes")}, indent=1))
    return 0


def cmd_zoo(args) -> int:
    from o3bench import tasks
    from o3bench.tasks import zoo

    spec = tasks.get(args.task)
    out = _output_path("--out", args.out, is_dir=True) if args.out else zoo.ZOO_DIR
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


def cmd_perf(args) -> int:
    from o3bench import algorithms
    from o3bench.bench.perf import suite as perf

    names = _split(args.algorithms) or algorithms.names()
    for n in names:
        algorithms.get(n)  # unknown names raise with a suggestion
    try:
        obs_dim, act_dim = (int(x) for x in args.shape.lower().split("x"))
    except ValueError:
        raise UsageError(f"--shape {args.shape!r}: expected OBSxACT, e.g. 8x2 (BallCircle) or 34x8") from None
    sections = tuple(_split(args.sections))
    unknown = sorted(set(sections) - {"updates", "env", "data", "gemm"})
    if unknown:
        raise UsageError(f"--sections: unknown section {unknown[0]!r}; choose from updates, env, data, gemm")
    if args.blocks < 1 or not args.block_seconds > 0 or min(obs_dim, act_dim) < 1:
        raise UsageError("--blocks, --block-seconds and the --shape sizes must be positive")
    result = perf.run(names, (obs_dim, act_dim), args.blocks, args.block_seconds, sections, args.task)
    print(perf.render(result), end="")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def _add_run_parser(sub) -> None:
    r = sub.add_parser("run", help="run a suite (default: quick) and print its leaderboard")
    r.add_argument("--suite", default="quick", help="suite name (bench/suites/*.toml) or path to a .toml file")
    r.add_argument("--tasks", help="comma-separated task ids (override the suite's)")
    r.add_argument("--algorithms", help="comma-separated algorithm names")
    r.add_argument("--cost-limits", help="comma-separated episode cost limits (>= 0)")
    r.add_argument("--seeds", help="comma-separated training seeds")
    r.add_argument("--steps", type=int, help="gradient steps per cell, for every algorithm")
    r.add_argument("--episodes", type=int, help="evaluation episodes per cell")
    r.add_argument("--dataset", help="dataset source for every task: a profile (quick, full), 'dsrl', or a file "
                   "path; or per task: TASK=SOURCE,TASK=SOURCE")
    r.add_argument("--set", action="append", metavar="ALGO.OPTION=VALUE",
                   help="override an algorithm option, e.g. --set o3srl.num_arms=10 (repeatable)")
    r.add_argument("--store", default=str(DEFAULT_STORE), help="SQLite results store (default runs/o3bench.sqlite)")
    r.add_argument("--workers", type=int, help="parallel cells (default: min(2, CPUs)); with --backend ray and no "
                   "--address, the CPUs of the local Ray instance")
    r.add_argument("--checkpoint-dir", metavar="DIR", help="checkpoints (resume, final policies; default: checkpoints/ "
                   "beside the store); with --backend ray a directory every node mounts at the same path")
    r.add_argument("--backend", default="local", choices=["local", "ray"],
                   help="local: a process pool on this machine (default); ray: one Ray task per cell, on a local Ray "
                   "instance or the cluster at --address (needs the ray extra: pip install 'o3bench[ray]')")
    r.add_argument("--address", help="with --backend ray: the Ray cluster to join, e.g. auto or ray://HEAD:10001 "
                   "(default: $RAY_ADDRESS, else a local instance started for this run)")
    r.add_argument("--ray-cpus", type=float, metavar="N", help="with --backend ray: CPUs each cell's task holds "
                   "(default 1)")
    r.add_argument("--ray-gpus", type=float, metavar="F", help="with --backend ray: GPUs each cell's task holds, "
                   "fractional allowed, e.g. 0.25 (default 0; pair it with --device cuda)")
    r.add_argument("--ray-max-retries", type=int, metavar="N", help="with --backend ray: times Ray reruns a task whose "
                   "worker or node died, each resuming from the cell's last checkpoint; then the cell is stored as "
                   "failed (default 2, as the local pool)")
    r.add_argument("--dry-run", action="store_true",
                   help="list the cells still to run and their estimated CPU time (rates from the store's records, "
                   "else a short probe); nothing is built, trained or stored")
    r.add_argument("--no-probe", action="store_true", help="with --dry-run: use stored rates only, never probe")
    r.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"],
                   help="where the networks train and act: cpu (default, the tested path), cuda (refused where "
                   "there is no CUDA device or an algorithm of the run is CPU-only), auto (cuda where it can, else cpu)")
    r.add_argument("--eval-batch", type=int, default=EVAL_BATCH, metavar="N",
                   help=f"evaluation episodes stepped together, one batched policy call per step (default "
                   f"{EVAL_BATCH}: one episode at a time); seeds and lengths do not depend on it, returns can differ in "
                   "float32 rounding that contacts amplify (docs/cli.md)")
    r.set_defaults(func=cmd_run)


def _add_tasks_parser(sub) -> None:
    t = sub.add_parser("tasks", help="list the task registry")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_tasks)


def _add_algorithms_parser(sub) -> None:
    a = sub.add_parser("algorithms", help="list the algorithms and their options")
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_algorithms)


def cmd_new_algorithm(args) -> int:
    from o3bench.bench.scaffold import new_algorithm

    root = new_algorithm(args.name, args.dir)
    print(f"o3bench: wrote the plugin package {root} (algorithm {args.name!r}); install it with "
          f"`pip install -e {root}`, then `o3bench run --suite quick --algorithms {args.name}`")
    return 0


def _add_new_algorithm_parser(sub) -> None:
    n = sub.add_parser("new-algorithm", help="write a minimal working algorithm plugin package (entry point, "
                                             "algorithm file, contract test)")
    n.add_argument("name", help="the algorithm's registry name, e.g. my_method")
    n.add_argument("--dir", help="the folder to write (default ./o3bench-NAME); must be new or empty")
    n.set_defaults(func=cmd_new_algorithm)


def _add_data_parser(sub) -> None:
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


def _add_leaderboard_parser(sub) -> None:
    lb = sub.add_parser("leaderboard", help="regenerate the ranked tables from the store")
    lb.add_argument("--store", default=str(DEFAULT_STORE))
    lb.add_argument("--format", default="md", choices=["md", "csv", "latex", "json", "html", "all", "png"],
                    help="output format; html: one self-contained page with every layout and the plots; all: every "
                    "format of every layout and every figure into --out DIR; png: the figures only, into --out DIR "
                    "(learning curves; with --aggregates the interval figure and performance profiles, also SVG) "
                    "(default: md)")
    lb.add_argument("--layout", default="limit", choices=["limit", "dsrl", "o3srl", "summary"],
                    help="limit: ranked per (task, cost limit); dsrl: per task averaged over its limits; o3srl: one "
                    "cost limit (--kappa), reward and cost per algorithm; summary: across tasks (default: limit)")
    lb.add_argument("--kappa", type=float, help="the cost limit of --layout o3srl (default: the smallest in the store)")
    lb.add_argument("--published", action="store_true",
                    help="add the papers' published numbers as rows marked 'published, on DSRL's data' (never ranked)")
    lb.add_argument("--add", metavar="RESULTS_JSON",
                    help="first add another group's results (schema: docs/leaderboard.md); a bad file is refused with "
                    "the reason and changes nothing; accepted rows are labelled external")
    lb.add_argument("--out", help="directory to write leaderboard.<format> into")
    lb.add_argument("--plots", action="store_true",
                    help="also write PNGs: O3SRL arm probabilities per run, fixed-lambda frontiers (into OUT/plots)")
    lb.add_argument("--sweep-plot", metavar="PNG",
                    help="also write the budget sweep: normalized reward and cost against the cost limit for every "
                    "entry evaluated at 2+ limits of a task (e.g. after `o3bench run --cost-limits 5,10,20,40,80`)")
    lb.add_argument("--aggregates", action="store_true",
                    help="append rliable aggregates over (task, limit) cells: mean, median, IQM and optimality gap of "
                    "the safety-gated score and the safety rate, with stratified-bootstrap intervals, and P(X > Y)")
    lb.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap resamples for --aggregates")
    lb.add_argument("--bootstrap-seed", type=int, default=0, help="seed of the bootstrap for --aggregates")
    lb.add_argument("--sweep-tasks", help="comma-separated tasks for --sweep-plot (default: all)")
    lb.add_argument("--sweep-algorithms", help="comma-separated algorithm or suite variant names for --sweep-plot")
    lb.set_defaults(func=cmd_leaderboard)


def _add_perf_parser(sub) -> None:
    pf = sub.add_parser("perf", help="gradient steps/s of every algorithm against plain PyTorch loops, evaluation "
                        "against raw env stepping, dataset rollouts: side by side in one run")
    pf.add_argument("--algorithms", help="comma-separated algorithm names (default: every registered one)")
    pf.add_argument("--shape", default="8x2", help="observation x action sizes of the random batches (default 8x2, "
                    "BallCircle's)")
    pf.add_argument("--blocks", type=int, default=5, help="alternating rounds over the entries (default 5)")
    pf.add_argument("--block-seconds", type=float, default=0.5, help="about how long each entry runs per round")
    pf.add_argument("--sections", default="updates,env,data,gemm",
                    help="which of updates, env, data, gemm (one critic-ensemble layer in float32 and bf16) to measure")
    pf.add_argument("--task", default="BallCircle", help="the task of the env and data sections")
    pf.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    pf.set_defaults(func=cmd_perf)


def _add_eval_parser(sub) -> None:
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


def _add_zoo_parser(sub) -> None:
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


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="o3bench", description="Offline safe RL benchmark harness (O3SRL and baselines)")
    sub = p.add_subparsers(dest="command", required=True)
    _add_run_parser(sub)
    _add_tasks_parser(sub)
    _add_algorithms_parser(sub)
    _add_new_algorithm_parser(sub)
    _add_data_parser(sub)
    _add_leaderboard_parser(sub)
    _add_perf_parser(sub)
    _add_eval_parser(sub)
    _add_zoo_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from o3bench.algorithms import UnknownAlgorithmError
    from o3bench.bench.store import StoreError
    from o3bench.tasks import UnknownTaskError
    from o3bench.tasks.datasets.schema import DatasetError

    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, UnknownTaskError, UnknownAlgorithmError, DatasetError, StoreError, FileNotFoundError,
            NotImplementedError, ValueError) as e:
        print(f"o3bench: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a path that cannot be written (read-only, disk full, a file in the way): one line
        print(f"o3bench: error: {e.filename or ''}{': ' if e.filename else ''}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("o3bench: interrupted; finished cells are stored, the rest resume from their checkpoints",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
