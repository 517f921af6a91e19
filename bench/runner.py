"""The grid runner: skip finished cells, run the rest on a local process pool, store each record
as soon as its cell ends."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

from bench.cell import Cell, run_cell
from bench.store import Store


def pending(cells: list[Cell], store: Store) -> list[Cell]:
    done = store.finished_keys()
    return [c for c in cells if c.key not in done]


def _exit_with_parent(parent_pid: int) -> None:
    """A pool worker whose driver died (killed, or its terminal closed) would otherwise sit blocked on
    the task queue, or train on, forever; checkpoints are written atomically, so exiting is safe."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            os._exit(3)


def _worker_init(parent_pid: int) -> None:
    import torch

    torch.set_num_threads(1)
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()


def run_grid(cells: list[Cell], store: Store, checkpoint_dir: str | Path, workers: int = 1, log=None) -> dict:
    """Run every unfinished cell; returns counts. Failed cells are stored with their reason."""
    log = log or (lambda msg: tqdm.write(msg, file=sys.stderr))
    todo = pending(cells, store)
    summary = {"cells": len(cells), "skipped": len(cells) - len(todo), "ok": 0, "failed": 0}
    if not todo:
        return summary
    bar = tqdm(total=len(todo), desc="cells", unit="cell", file=sys.stderr, dynamic_ncols=True)

    def finish(record: dict) -> None:
        store.put(record)
        summary[record["status"]] += 1
        if record["status"] == "ok":
            reward = record["normalized_reward"]  # None where the task has no reference returns (HumanoidVelocity)
            log(f"done   {record['label']}/{record['task']}/k{record['cost_limit']:g}/s{record['seed']}: "
                f"reward {'n/a' if reward is None else format(reward, '.3f')} cost {record['normalized_cost']:.3f} "
                f"({record['run']['wall_seconds']:.0f}s)")
        else:
            log(f"FAILED {record['label']}/{record['task']}/k{record['cost_limit']:g}/s{record['seed']}: "
                f"{record['failure']}")
        bar.update(1)

    try:
        if workers <= 1:
            for cell in todo:
                finish(run_cell(cell, checkpoint_dir, show_progress=sys.stderr.isatty(), log=log))
        else:
            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                     initargs=(os.getpid(),)) as pool:
                futures = [pool.submit(run_cell, c, str(checkpoint_dir), False, os.getpid()) for c in todo]
                for fut in as_completed(futures):
                    finish(fut.result())
    finally:
        bar.close()
    return summary
