"""The grid runner: skip finished cells, run the rest on a local process pool, store each record
as soon as its cell ends.

Cells that share one training (``Cell.checkpoint_name``: same algorithm, task, seed, resolved config
and dataset setup, and the limit only where it changes the model) form a *training group*. One cell
of a group (the leader) trains, writes the checkpoint and evaluates its limit; only after its final
checkpoint exists do the others run, each evaluating that checkpoint at its own limit without
training or writing (``run_cell(evaluate_only=True)``). So no two processes ever write one
checkpoint, every shared model is trained once, and a group whose model is already trained (a
later ``--cost-limits`` sweep) costs only evaluations, spread over the workers.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path

from tqdm import tqdm

from bench.cell import Cell, checkpoint_is_final, failed_record, run_cell
from bench.evaluate import EVAL_BATCH
from bench.store import Store


def pending(cells: list[Cell], store: Store) -> list[Cell]:
    done = store.finished_keys()
    return [c for c in cells if c.key not in done]


def training_groups(cells: list[Cell]) -> list[list[Cell]]:
    """Cells grouped by the training they share, groups and cells in the order given."""
    groups: dict[object, list[Cell]] = {}
    for i, c in enumerate(cells):
        try:
            key: object = c.checkpoint_name()
        except (ValueError, TypeError):  # an invalid config: the cell runs alone and fails with the reason
            key = ("invalid", i)
        groups.setdefault(key, []).append(c)
    return list(groups.values())


def _shared_failure(leader: dict) -> str:
    return (f"the training this cell shares failed (evaluated first at cost limit {leader['cost_limit']:g}): "
            f"{leader['failure']}")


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


def run_grid(cells: list[Cell], store: Store, checkpoint_dir: str | Path, workers: int = 1, log=None,
             eval_batch: int = EVAL_BATCH, device: str = "cpu") -> dict:
    """Run every unfinished cell, training each shared model once; returns counts. Failed cells are
    stored with their reason. ``trainings``: records whose run took gradient steps. ``eval_batch``:
    episodes each cell evaluates together (``bench.evaluate``); ``device``: where every cell's networks
    live (``bench.devices.resolve_device`` chose it)."""
    log = log or (lambda msg: tqdm.write(msg, file=sys.stderr))
    todo = pending(cells, store)
    summary = {"cells": len(cells), "skipped": len(cells) - len(todo), "ok": 0, "failed": 0, "trainings": 0}
    if not todo:
        return summary
    groups = training_groups(todo)
    bar = tqdm(total=len(todo), desc="cells", unit="cell", file=sys.stderr, dynamic_ncols=True)
    ckpt_dir = Path(checkpoint_dir)

    def finish(record: dict) -> None:
        store.put(record)
        summary[record["status"]] += 1
        summary["trainings"] += bool((record.get("training") or {}).get("trained"))
        name = f"{record['label']}/{record['task']}/k{record['cost_limit']:g}/s{record['seed']}"
        if record["status"] == "ok":
            reward = record["normalized_reward"]  # None where the task has no reference returns (HumanoidVelocity)
            how = "" if record["training"]["trained"] else ", evaluated a trained model"
            log(f"done   {name}: reward {'n/a' if reward is None else format(reward, '.3f')} cost "
                f"{record['normalized_cost']:.3f} ({record['run']['wall_seconds']:.0f}s{how})")
        else:
            log(f"FAILED {name}: {record['failure']}")
        bar.update(1)

    def trained(group: list[Cell]) -> bool:
        try:
            return checkpoint_is_final(ckpt_dir / group[0].checkpoint_name())
        except (ValueError, TypeError):
            return False

    try:
        if workers <= 1:
            for group in groups:
                leader = run_cell(group[0], checkpoint_dir, show_progress=sys.stderr.isatty(), log=log,
                                  eval_batch=eval_batch, device=device)
                finish(leader)
                ready = len(group) > 1 and trained(group)
                for cell in group[1:]:
                    finish(run_cell(cell, checkpoint_dir, log=log, evaluate_only=True, eval_batch=eval_batch,
                                    device=device) if ready
                           else failed_record(cell, _shared_failure(leader)))
        else:
            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                     initargs=(os.getpid(),)) as pool:
                def submit(cell: Cell, evaluate_only: bool) -> Future:
                    return pool.submit(run_cell, cell, str(checkpoint_dir), False, os.getpid(), print, evaluate_only,
                                       eval_batch, device)

                followers: dict[Future, list[Cell]] = {}  # a leader's future -> the cells waiting on its training
                running: set[Future] = set()
                for group in groups:
                    if trained(group):  # trained earlier: every limit is an evaluation, all in parallel
                        running.update(submit(c, True) for c in group)
                    else:
                        fut = submit(group[0], False)
                        followers[fut] = group[1:]
                        running.add(fut)
                while running:
                    done, running = wait(running, return_when=FIRST_COMPLETED)
                    for fut in done:
                        record = fut.result()
                        finish(record)
                        rest = followers.pop(fut, [])
                        if rest and trained(rest):
                            running.update(submit(c, True) for c in rest)
                        else:
                            for cell in rest:
                                finish(failed_record(cell, _shared_failure(record)))
    finally:
        bar.close()
    return summary
