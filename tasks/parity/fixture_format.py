"""What both reference recorders share (Bullet-Safety-Gym's and Safety-Gymnasium's): compact number
formatting, space summaries, the fixtures' JSON layout and their writing, and silencing chatty imports. Pure stdlib and
numpy, no o3bench imports: the recorders load this file by path inside their own old venvs."""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np


def sig(x: float, digits: int = 6) -> float:
    """x rounded to ``digits`` significant digits (as a plain float, for compact JSON)."""
    x = float(x)
    if x == 0.0 or not math.isfinite(x):
        return x
    return float(f"{x:.{digits}g}")


def sig_list(xs, digits: int = 6) -> list:
    return [sig(x, digits) for x in np.asarray(xs, dtype=np.float64).ravel()]


def space_summary(space) -> dict:
    """Shape, dtype and bounds of a Box (one number where every bound is the same)."""
    low, high = np.asarray(space.low), np.asarray(space.high)
    same = np.all(low == low.ravel()[0]) and np.all(high == high.ravel()[0])
    return {
        "shape": list(space.shape), "dtype": str(space.dtype),
        "low": float(low.ravel()[0]) if same else low.tolist(),
        "high": float(high.ravel()[0]) if same else high.tolist(),
    }


def dumps(obj, indent: int = 0) -> str:
    """JSON with one line per list of numbers: small, and readable in a diff."""
    pad, inner = " " * indent, " " * (indent + 1)
    compact = json.dumps(obj, separators=(", ", ": "))
    if len(compact) <= 160 or not isinstance(obj, (dict, list)):
        return compact
    if isinstance(obj, dict):
        items = [f"{inner}{json.dumps(k)}: {dumps(v, indent + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, list) and any(isinstance(v, (dict, list)) for v in obj):
        return "[\n" + ",\n".join(inner + dumps(v, indent + 1) for v in obj) + "\n" + pad + "]"
    return compact


@contextlib.contextmanager
def silenced(stderr: bool = False):
    """Send stdout (and stderr, and Python warnings, if asked) to /dev/null at the descriptor level:
    the simulators print on connect and import, and ``--speed`` answers in JSON on stdout."""
    streams = (1, 2) if stderr else (1,)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in streams]
    with open(os.devnull, "w") as null, warnings.catch_warnings():
        if stderr:
            warnings.simplefilter("ignore")
        for fd in streams:
            os.dup2(null.fileno(), fd)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in zip(streams, saved):
                os.dup2(copy, fd)
                os.close(copy)


def write_fixtures(task_ids: list[str], record_task, episodes: int, out_dir: str | Path) -> list[Path]:
    """Record each task (``record_task(task_id, episodes)``, a fixture dict) and write it to
    ``out_dir/<task>.json`` through a temporary file, so an interrupted recording leaves the old
    fixture whole; reports each file on stderr."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for task_id in task_ids:
        start = time.perf_counter()
        fixture = record_task(task_id, episodes)
        path = out / f"{task_id}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(dumps(fixture) + "\n")
        tmp.replace(path)
        print(f"{task_id}: wrote {path} ({path.stat().st_size / 1024:.0f} KB, "
              f"{time.perf_counter() - start:.1f} s)", file=sys.stderr)
        written.append(path)
    return written
