"""`o3bench leaderboard`: the tables, figures and page of a store (read-only unless --add)."""

from __future__ import annotations

import sys
from pathlib import Path

from o3bench.bench.cli.common import DEFAULT_STORE, UsageError, split_list


def _write_all(records: list[dict], args, bootstrap: dict | None) -> None:
    """``--format all``: every format of every layout, and every figure, into ``--out``."""
    from o3bench.leaderboard.layouts import LAYOUTS
    from o3bench.leaderboard.plots import figures, learning_curve_pngs
    from o3bench.leaderboard.render import EXTENSIONS, FORMATS, render

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    # Drawn once, for the page and for the PNG files (the slowest part of --format all).
    curve_pngs = learning_curve_pngs([r for r in records if not r.get("external")])
    for fmt in FORMATS:
        for layout in (LAYOUTS if fmt != "html" else ("all",)):
            # The aggregates (a bootstrap each time) go where they belong: the page and limit-md.
            with_aggregates = fmt == "html" or (fmt == "md" and layout == "limit")
            text = render(records, fmt, "limit" if fmt == "html" else layout, args.kappa, args.published,
                          bootstrap if with_aggregates else None, curve_pngs)
            name = "leaderboard" + ("" if fmt == "html" else f"-{layout}") + f".{EXTENSIONS[fmt]}"
            (out / name).write_text(text)
            written.append(name)
    written += [p.name for p in figures(records, out, bootstrap, curve_pngs)]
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
            png = budget_sweep(records, args.sweep_plot, tasks=split_list(args.sweep_tasks),
                               labels=split_list(args.sweep_algorithms))
        except ValueError as e:
            raise UsageError(str(e)) from None
        print(f"o3bench leaderboard: budget sweep plot {png}", file=sys.stderr)
    if text is not None and not (args.format == "html" and args.out):
        print(text, end="" if text.endswith("\n") else "\n")
    return 0


def add_parser(sub) -> None:
    lb = sub.add_parser("leaderboard", help="regenerate the ranked tables from the store")
    lb.add_argument("--store", default=str(DEFAULT_STORE))
    lb.add_argument("--format", default="md", choices=["md", "csv", "latex", "json", "html", "all", "png"],
                    help="output format; html: one self-contained page with every layout and the plots; all: every "
                    "format of every layout and every figure into --out DIR; png: the figures only, into --out DIR "
                    "(learning curves; with --aggregates the interval figure and performance profiles, also SVG) "
                    "(default: md)")
    lb.add_argument("--layout", default="limit", choices=["limit", "dsrl", "o3srl", "summary", "budget"],
                    help="limit: ranked per (task, cost limit); dsrl: per task averaged over its limits; o3srl: one "
                    "cost limit (--kappa), reward and cost per algorithm; summary: across tasks; budget: reward and the episode "
                    "cost in cost units at every limit (default: limit)")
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
