"""The o3bench command line: one module per subcommand (``run``, ``listing`` for tasks, algorithms
and new-algorithm, ``data``, ``leaderboard``, ``evaluation`` for eval, ``zoo``, ``perf``), the
shared pieces in ``common``. Building a suite's cells is the bench layer's (``bench.grid``)."""

from __future__ import annotations

import argparse
import sys

from o3bench.bench.cli import data, evaluation, leaderboard, listing, perf, run, zoo
from o3bench.bench.cli.common import DEFAULT_STORE, EVAL_BATCH, UsageError
from o3bench.bench.cli.run import build_cells

__all__ = ["DEFAULT_STORE", "EVAL_BATCH", "UsageError", "build_cells", "main", "parser"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="o3bench", description="Offline safe RL benchmark harness (O3SRL and baselines)")
    sub = p.add_subparsers(dest="command", required=True)
    run.add_parser(sub)
    listing.add_tasks_parser(sub)
    listing.add_algorithms_parser(sub)
    listing.add_new_algorithm_parser(sub)
    data.add_parser(sub)
    leaderboard.add_parser(sub)
    perf.add_parser(sub)
    evaluation.add_parser(sub)
    zoo.add_parser(sub)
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
