"""The grid runner: skip finished cells, run the rest on a local process pool, store each record
as soon as its cell ends.

Cells that share one training (``Cell.checkpoint_name``: same algorithm, task, seed, resolved config
and dataset setup, and the limit only where it changes the model) form a *training group*. One cell
of a group (the leader) trains, writes the checkpoint and evaluates its limit; only after its final
checkpoint exists do the others run, each evaluating that checkpoint at its own limit without
training or writing (``run_cell(evaluate_only=True)``). So no two processes ever write one
checkpoint, every shared model is trained once, and a group whose model is already trained (a
later ``--cost-limits`` sweep) costs only evaluations, spread over the workers.

Workers are processes of their own, each with its own pipe (``WorkerPool``): a worker that dies (killed,
out of memory) costs only the cell it was running, which is retried from its last checkpoint up to
``WORKER_DEATHS_ALLOWED`` times and then stored as failed with the reason; the other workers go on.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sqlite3
import sys
import threading
import time
from collections import deque
from functools import partial
from multiprocessing.connection import wait
from pathlib import Path

from tqdm import tqdm

from o3bench.bench.cell import Cell, checkpoint_is_final, failed_record, run_cell
from o3bench.bench.evaluate import EVAL_BATCH
from o3bench.bench.store import Store, StoreError

WORKER_DEATHS_ALLOWED = 2  # a cell whose worker dies a third time is stored as failed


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


def _worker_main(conn, parent_pid: int) -> None:
    """A pool worker: run the cells sent down ``conn``, send each record back; None ends it."""
    import torch

    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle; it stops the workers
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()
    while (job := conn.recv()) is not None:
        cell, checkpoint_dir, evaluate_only, eval_batch, device = job
        conn.send(run_cell(cell, checkpoint_dir, False, parent_pid, print, evaluate_only, eval_batch, device))


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit status {exitcode}"


class WorkerPool:
    """``workers`` spawned processes, one pipe each, so a death is the death of one known cell."""

    def __init__(self, workers: int, checkpoint_dir: str, eval_batch: int = EVAL_BATCH, device: str = "cpu") -> None:
        self.size = workers
        self.checkpoint_dir = checkpoint_dir
        self.eval_batch, self.device = eval_batch, device
        self.ctx = mp.get_context("spawn")
        self.idle: list[tuple] = []
        self.busy: dict = {}  # conn -> (process, job)

    def _start(self) -> tuple:
        mine, theirs = self.ctx.Pipe()
        proc = self.ctx.Process(target=_worker_main, args=(theirs, os.getpid()), daemon=True)
        proc.start()
        theirs.close()
        return proc, mine

    def can_take(self) -> bool:
        return len(self.busy) < self.size

    def submit(self, job) -> None:
        cell, evaluate_only = job
        while self.idle:
            proc, conn = self.idle.pop()
            try:  # a worker may have died while idle (killed): then it takes nothing
                conn.send((cell, self.checkpoint_dir, evaluate_only, self.eval_batch, self.device))
            except OSError:
                conn.close()
                proc.join(5)
                continue
            self.busy[conn] = (proc, job)
            return
        proc, conn = self._start()
        conn.send((cell, self.checkpoint_dir, evaluate_only, self.eval_batch, self.device))
        self.busy[conn] = (proc, job)

    def results(self) -> list[tuple]:
        """Block until a worker answers or dies: [(job, record or None, why it died)]."""
        ready = wait(list(self.busy) + [p.sentinel for p, _ in self.busy.values()])
        out = []
        for conn, (proc, job) in list(self.busy.items()):
            if conn not in ready and proc.sentinel not in ready:
                continue
            try:
                record = conn.recv()
            except (EOFError, OSError):  # died mid-cell; its checkpoints are whole, the retry resumes
                proc.join(5)
                out.append((job, None, _death(proc.exitcode)))
                conn.close()
            else:
                self.idle.append((proc, conn))
                out.append((job, record, None))
            del self.busy[conn]
        return out

    def close(self) -> None:
        for proc, conn in self.idle:
            try:
                conn.send(None)
            except OSError:
                pass
        for proc, _ in list(self.busy.values()):  # interrupted: cells in flight resume from their checkpoints
            proc.terminate()
        for proc, _ in self.idle + list(self.busy.values()):
            proc.join(10)
            if proc.is_alive():
                proc.kill()


def run_grid(cells: list[Cell], store: Store, checkpoint_dir: str | Path, workers: int = 1, log=None,
             eval_batch: int = EVAL_BATCH, device: str = "cpu", make_pool=None) -> dict:
    """Run every unfinished cell, training each shared model once; returns counts. Failed cells are
    stored with their reason. ``trainings``: records whose run took gradient steps. ``eval_batch``:
    episodes each cell evaluates together (``bench.evaluate``); ``device``: where every cell's networks
    live (``bench.devices.resolve_device`` chose it). ``make_pool``: builds the pool the cells run on
    instead of the local ``WorkerPool`` (``bench.ray_backend.RayPool``: same interface), whatever
    ``workers`` says; grouping, skipping and storing stay here, in the driver."""
    log = log or (lambda msg: tqdm.write(msg, file=sys.stderr))
    todo = pending(cells, store)
    summary = {"cells": len(cells), "skipped": len(cells) - len(todo), "ok": 0, "failed": 0, "trainings": 0}
    if not todo:
        return summary
    groups = training_groups(todo)
    bar = tqdm(total=len(todo), desc="cells", unit="cell", file=sys.stderr, dynamic_ncols=True)
    run = _GridRun(store, Path(checkpoint_dir), summary, bar, log, eval_batch, device)
    try:
        if workers <= 1 and make_pool is None:
            run.serial(groups)
        else:
            pool = make_pool() if make_pool else WorkerPool(workers, str(checkpoint_dir), eval_batch, device)
            try:
                run.pooled(groups, pool)
            finally:
                pool.close()
    finally:
        bar.close()
    return summary


class _GridRun:
    """One ``run_grid`` call: stores each record as it comes, counts into ``summary``, and runs the
    training groups in this process (``serial``) or on a pool (``pooled``)."""

    def __init__(self, store: Store, ckpt_dir: Path, summary: dict, bar, log, eval_batch: int, device: str) -> None:
        self.store, self.ckpt_dir, self.summary, self.bar, self.log = store, ckpt_dir, summary, bar, log
        self.eval_batch, self.device = eval_batch, device

    def finish(self, record: dict) -> None:
        store, summary, log = self.store, self.summary, self.log
        name = f"{record['label']}/{record['task']}/k{record['cost_limit']:g}/s{record['seed']}"
        try:
            stored = store.put(record)
        except (sqlite3.Error, OverflowError) as e:  # disk full, read-only, a value SQLite cannot hold: stop
            raise StoreError(f"{store.path}: could not store cell {name} ({e}); rows stored before are intact and "
                             f"trained checkpoints kept, so a rerun once the store is writable only evaluates "
                             f"it again") from e
        self.bar.update(1)
        trained = bool((record.get("training") or {}).get("trained"))
        if not stored:  # another run on this store finished the cell first; its row stands
            summary["skipped"] += 1
            # Said, because it is the one sign of a model trained twice (the training locks prevent it).
            also = f" (this run trained its model too: {record['run']['steps_this_run']} steps)" if trained else ""
            log(f"skip   {name}: stored meanwhile by another run{also}")
            return
        summary[record["status"]] += 1
        summary["trainings"] += trained
        if record["status"] == "ok":
            reward = record["normalized_reward"]  # None where the task has no reference returns (HumanoidVelocity)
            how = "" if record["training"]["trained"] else ", evaluated a trained model"
            log(f"done   {name}: reward {'n/a' if reward is None else format(reward, '.3f')} cost "
                f"{record['normalized_cost']:.3f} ({record['run']['wall_seconds']:.0f}s{how})")
        else:
            log(f"FAILED {name}: {record['failure']}")

    def stored_meanwhile(self, cell: Cell) -> bool:
        """Another run on this store finished the cell since this one started: skip it."""
        if not self.store.is_finished(cell.key):
            return False
        self.summary["skipped"] += 1
        self.bar.update(1)
        return True

    def trained(self, group: list[Cell]) -> bool:
        try:
            return checkpoint_is_final(self.ckpt_dir / group[0].checkpoint_name())
        except (ValueError, TypeError):
            return False

    def followed(self, leader: dict, rest: list[Cell]) -> list:
        """After a leader: its group's evaluations, or their failed records if the training failed."""
        if rest and self.trained(rest):
            return [(c, True) for c in rest]
        for cell in rest:
            self.finish(failed_record(cell, _shared_failure(leader)))
        return []

    def serial(self, groups: list[list[Cell]]) -> None:
        """Every group in this process: its leader trains, then the rest evaluate its checkpoint."""
        run = partial(run_cell, checkpoint_dir=self.ckpt_dir, log=self.log, eval_batch=self.eval_batch,
                      device=self.device)
        for group in groups:
            if self.stored_meanwhile(group[0]):
                rest = [c for c in group[1:] if not self.stored_meanwhile(c)]
                evaluations = [(c, bool(rest) and self.trained(rest)) for c in rest]
            else:
                leader = run(group[0], show_progress=sys.stderr.isatty())
                self.finish(leader)
                evaluations = self.followed(leader, group[1:])
            for cell, evaluate_only in evaluations:
                if not self.stored_meanwhile(cell):
                    self.finish(run(cell, evaluate_only=evaluate_only))

    def pooled(self, groups: list[list[Cell]], pool) -> None:
        """Leaders (and groups trained earlier) on the pool; a leader's followers join the queue once
        it is stored; a cell whose worker died is retried from its last checkpoint, up to a limit."""
        queue: deque = deque()
        followers: dict[tuple, list[Cell]] = {}  # a leader's key -> the cells waiting on its training
        deaths: dict[tuple, int] = {}
        for group in groups:
            if self.trained(group):  # trained earlier: every limit is an evaluation, all in parallel
                queue.extend((c, True) for c in group)
            else:
                followers[group[0].key] = group[1:]
                queue.append((group[0], False))
        while queue or pool.busy:
            while queue and pool.can_take():
                job = queue.popleft()
                if self.stored_meanwhile(job[0]):  # a leader's followers then train or evaluate as one
                    rest = followers.pop(job[0].key, []) if not job[1] else []
                    queue.extend((c, self.trained(rest)) for c in rest)
                    continue
                pool.submit(job)
            for job, record, died in pool.results():
                cell = job[0]
                if record is None:
                    deaths[cell.key] = deaths.get(cell.key, 0) + 1
                    if deaths[cell.key] <= WORKER_DEATHS_ALLOWED:
                        self.log(f"worker running {cell.describe()} died ({died}); retrying it from its "
                                 f"last checkpoint")
                        queue.appendleft(job)
                        continue
                    record = failed_record(cell, f"its worker process died {deaths[cell.key]} times "
                                                 f"(last: {died}; out of memory?)")
                self.finish(record)
                queue.extend(self.followed(record, followers.pop(cell.key, []) if not job[1] else []))
