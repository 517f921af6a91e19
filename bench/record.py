"""The result record: one per cell, what the store writes (as JSON, beside its key columns) and
the leaderboard reads. Its layout is versioned by ``record_format``; a record without one was
written before the field existed (format 0: the same keys, read as they are).

The types below say what each key holds. The leaderboard needs only the record's own keys: the
cell's identity, its status, the normalized scores and the evaluation; algorithm internals stay in
``algorithm_report`` (read only by plots of that algorithm) and the label is a display name,
never parsed.
"""

from __future__ import annotations

import math
from typing import Literal, TypedDict

RECORD_FORMAT = 1


class Evaluation(TypedDict):
    """The cell's evaluation episodes (``bench.evaluate``)."""

    cost_limit: float
    episodes: int
    episode_seeds: list[int]
    returns: list[float]
    costs: list[float]
    lengths: list[int]
    mean_return: float
    mean_cost: float
    normalized_reward: float | None  # None where the task has no reference returns (HumanoidVelocity)
    normalized_cost: float
    safe: bool
    reward_min: float | None
    reward_max: float | None


class Training(TypedDict):
    """Which training the record evaluates."""

    checkpoint: str  # the checkpoint file's name
    trained: bool  # this run took gradient steps (else it only evaluated a final checkpoint)
    shared: bool  # one training serves every cost limit


class Run(TypedDict, total=False):
    """How the cell ran: never part of its numbers."""

    wall_seconds: float
    date: str
    host: str
    gradient_steps: int
    steps_this_run: int
    train_seconds: float
    steps_per_s: float | None
    device: str  # only where the networks were not on the CPU


class Record(TypedDict, total=False):
    record_format: int
    # The cell: its key is (algorithm, task, cost_limit, seed, config_hash).
    algorithm: str
    label: str  # the suite's name for the entry (a variant name, else the algorithm)
    task: str
    cost_limit: float
    seed: int
    suite: str | None
    config: dict  # the resolved algorithm options
    config_hash: str
    # config_hash without the task's published values and action scale: the leaderboard's key for
    # telling one name's configs apart (absent in older records: config_hash stands in)
    entry_hash: str
    algorithm_config_hash: str
    setup: dict  # dataset, its seed and filters, episodes
    task_version: str
    cell: dict  # every field of ``bench.cell.Cell``, to rebuild it (replay)
    # The outcome.
    status: Literal["ok", "failed"]
    failure: str | None
    traceback: str
    dataset: dict  # source, path, file and content sha256, attributes, filters, sizes
    evaluation: Evaluation
    normalized_reward: float | None
    normalized_cost: float
    mean_return: float
    mean_cost: float
    safe: bool
    checkpoint: dict  # file, step, resumed_from
    training: Training
    curves: dict  # training metrics every ``every`` gradient steps (``bench.curves``)
    algorithm_report: dict  # the algorithm's own summary (O3SRL: the bandit's round log, the final lambda)
    run: Run
    provenance: dict  # o3bench version, git revision, library versions, machine


IDENTITY = ("algorithm", "task", "cost_limit", "seed", "config_hash", "status")
SCORES = ("normalized_reward", "normalized_cost")  # what the tables read of an ok record


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def problems(record: dict) -> list[str]:
    """What keeps ``record`` from being read as a result (empty when nothing): a missing key, a
    value of the wrong type, or a format this version does not know."""
    out = [f"lacks {k}" for k in IDENTITY if k not in record]
    if out:
        return out
    fmt = record.get("record_format", 0)
    if not isinstance(fmt, int) or isinstance(fmt, bool) or not 0 <= fmt <= RECORD_FORMAT:
        return [f"has record_format {fmt!r}, which this o3bench (format {RECORD_FORMAT}) cannot read: upgrade o3bench"]
    if record["status"] not in ("ok", "failed"):
        out.append(f"has status {record['status']!r} (ok or failed)")
    if not _number(record["cost_limit"]) or record["cost_limit"] < 0:
        out.append(f"has cost_limit {record['cost_limit']!r} (a number >= 0)")
    if not isinstance(record["seed"], int) or isinstance(record["seed"], bool):
        out.append(f"has seed {record['seed']!r} (an integer)")
    if record["status"] == "ok":
        out += [f"lacks {k}" for k in SCORES if k not in record]
        if "normalized_cost" in record and not _number(record["normalized_cost"]):
            out.append(f"has normalized_cost {record['normalized_cost']!r} (a finite number)")
        reward = record.get("normalized_reward")
        if reward is not None and not _number(reward):
            out.append(f"has normalized_reward {reward!r} (a finite number or null)")
    return out
