"""o3bench: a benchmark suite and leaderboard harness for offline safe reinforcement learning.

The public API, imported lazily (``import o3bench`` loads no torch):

- ``o3bench.make(task_id, **kwargs)``: a task's gymnasium environment (``info["cost"]`` per step);
- ``o3bench.task(task_id)`` / ``o3bench.task_ids()``: a task's ``TaskSpec`` and every task id;
- ``o3bench.get(name)`` / ``o3bench.algorithm_names()``: an algorithm class from the registry;
- ``o3bench.run_suite(suite, store=..., **options)``: ``o3bench run`` from Python;
- ``o3bench.read_store(path)``: the result records of a store, as the leaderboard reads them.

The rooms themselves are ``o3bench.tasks``, ``o3bench.algorithms``, ``o3bench.bench`` and
``o3bench.leaderboard``; ``o3bench.testing`` is the contract suite for algorithm plugins.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version as _version
from typing import Any

try:
    __version__ = _version("o3bench")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"


def make(task_id: str, **kwargs: Any):
    """The task's gymnasium environment (``o3bench.tasks.make``)."""
    from o3bench import tasks

    return tasks.make(task_id, **kwargs)


def task(task_id: str):
    """The task's ``TaskSpec``; an unknown id names the closest."""
    from o3bench import tasks

    return tasks.get(task_id)


def task_ids() -> list[str]:
    from o3bench import tasks

    return [s.id for s in tasks.all_specs()]


def get(name: str):
    """The registered algorithm class ``name`` (built-in or plugin); an unknown name names the closest."""
    from o3bench import algorithms

    return algorithms.get(name)


def algorithm_names() -> list[str]:
    from o3bench import algorithms

    return algorithms.names()


def run_suite(suite: str = "quick", store: str = "runs/results.sqlite", **options: Any) -> int:
    """Run a suite as ``o3bench run`` does and return its exit status. Options are run's flags with
    dashes as underscores (``workers=2``, ``algorithms="o3srl,bc_all"``, ``set=["o3srl.total_steps=100"]``);
    True stands for a flag without a value."""
    from o3bench.bench import cli

    argv = ["run", "--suite", str(suite), "--store", str(store)]
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if value is True:
            argv.append(flag)
        elif value is False or value is None:
            continue
        elif isinstance(value, (list, tuple)):
            for v in value:
                argv += [flag, str(v)]
        else:
            argv += [flag, str(value)]
    return cli.main(argv)


def read_store(path: str, status: str | None = "ok") -> list[dict]:
    """The records of a results store (``status=None``: failed cells too), opened read-only."""
    from o3bench.bench.store import Store

    return Store(path, readonly=True).records(status)


__all__ = ["make", "task", "task_ids", "get", "algorithm_names", "run_suite", "read_store", "__version__"]
