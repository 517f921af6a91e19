"""The soak: run a small grid again and again under random SIGKILLs of its workers and of its
driver, restart it until it finishes, and check each store against an uninterrupted reference run.

    python -m o3bench.bench.soak --rounds 10 --kills 6          # the figures in docs/reliability.md

Each kill lands while a run's pool is up (a kill while the driver still imports would test
nothing), at a random moment from then on.

A round passes when its store holds every cell of the reference exactly once, each ok and with the
reference's numbers (episode returns and costs, normalized reward and cost), and no partial or
set-aside checkpoint file is left. Prints one JSON summary; exit status 1 if any round failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def write_grid(work: Path, steps: int) -> Path:
    """A tiny dataset and a suite of 12 cells: three methods (BC-All trains once for both limits), two
    limits, two seeds. Returns the suite file."""
    from o3bench.tasks.datasets import builder

    data = work / "BallRun-soak.hdf5"
    if not data.exists():
        tiny = builder.Profile("quick", n_traj=30, oversample=1.5, noise_levels=(0.0, 1.0))
        saved = builder.PROFILES["quick"]
        builder.PROFILES["quick"] = tiny
        try:
            builder.build("BallRun", "quick", seed=0, out=data)
        finally:
            builder.PROFILES["quick"] = saved
    suite = work / "soak.toml"
    lines = ['tasks = ["BallRun"]', 'algorithms = ["bc_all", "bc_safe", "o3srl"]', "cost_limits = [5, 10]",
             "seeds = [1, 2]", "episodes = 2", "checkpoint_every = 50", "[dataset]", f"BallRun = {json.dumps(str(data))}"]
    for algo in ("bc_all", "bc_safe", "o3srl"):
        lines += [f"[algorithm_config.{algo}]", f"total_steps = {steps}", "hidden = 32", "batch_size = 64"]
    suite.write_text("\n".join(lines) + "\n")
    return suite


def _command(suite: Path, store: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "o3bench.bench.cli", "run", "--suite", str(suite), "--store", str(store),
            "--workers", str(workers)]


def _start(cmd: list[str], log) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)


def workers_of(pid: int) -> list[int]:
    """The pool workers of driver ``pid`` (spawned children; not multiprocessing's resource tracker)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if fields[1] == str(pid) and fields[0] not in ("Z", "X") and b"spawn_main" in cmdline:
            found.append(int(stat.parent.name))
    return found


def store_cells(store: Path) -> dict:
    """key -> what must equal the reference; plus the row count and how many cells resumed a training
    from one of its checkpoints (the faults hit a training mid-way, not only a start or an evaluation)."""
    with sqlite3.connect(store) as db:
        rows = db.execute("SELECT algorithm, task, cost_limit, seed, config_hash, status, record FROM results").fetchall()
    cells = {}
    resumed = 0
    for *key, status, text in rows:
        r = json.loads(text)
        ev = r.get("evaluation") or {}
        ck = r.get("checkpoint") or {}
        resumed += 0 < ck.get("resumed_from", 0) < ck.get("step", 0)
        cells[tuple(key)] = {"status": status, "returns": ev.get("returns"), "costs": ev.get("costs"),
                             "normalized_reward": r.get("normalized_reward"),
                             "normalized_cost": r.get("normalized_cost")}
    return {"cells": cells, "rows": len(rows), "resumed": resumed}


def compare(reference: dict, store: Path) -> dict:
    got = store_cells(store)
    ref = reference["cells"]
    lost = [k for k in ref if k not in got["cells"]]
    extra = [k for k in got["cells"] if k not in ref]
    different = [k for k in ref if k in got["cells"] and got["cells"][k] != ref[k]]
    # A .lock file a killed holder left is harmless (flock died with it); partial or set-aside
    # checkpoints are not.
    leftovers = sorted(p.name for p in (store.parent / "checkpoints").iterdir() if p.suffix in (".partial", ".corrupt"))
    return {"cells_checked": len(ref), "lost": len(lost), "duplicated": got["rows"] - len(got["cells"]) + len(extra),
            "different": len(different), "resumed_mid_training": got["resumed"], "leftover_files": leftovers}


def soak_round(suite: Path, store: Path, workers: int, kills: int, rng: random.Random, window: float, log,
               timeout: float = 900.0) -> dict:
    """Run the grid in ``store`` with up to ``kills`` SIGKILLs at random moments (a random worker, or
    the driver, then restarted), restarting until a run exits 0. Returns what was injected."""
    injected = {"worker": 0, "driver": 0, "restarts": 0}
    deadline = time.time() + timeout
    proc = _start(_command(suite, store, workers), log)
    try:
        while True:
            if time.time() > deadline:
                raise TimeoutError(f"the grid in {store} did not finish in {timeout:.0f}s")
            left = kills - injected["worker"] - injected["driver"]
            if left > 0:
                # A kill lands while cells are in flight: after the driver has started its pool (a kill
                # while it still imports would test nothing), at a random moment from then on.
                while proc.poll() is None and not workers_of(proc.pid) and time.time() < deadline:
                    time.sleep(0.1)
                time.sleep(rng.uniform(0.2, window))
            else:
                proc.wait(max(1.0, deadline - time.time()))
            if proc.poll() is not None:
                if proc.returncode == 0:  # finished (perhaps before every planned kill was made)
                    return injected
                # rc 1: a cell failed (its worker was killed too often); its row is pending again
                injected["restarts"] += 1
                proc = _start(_command(suite, store, workers), log)
                continue
            if left <= 0:
                continue
            pool = workers_of(proc.pid)
            if not pool:  # between its pool's workers (one died and is being replaced): wait for them
                continue
            if rng.random() < 0.6:
                os.kill(rng.choice(pool), signal.SIGKILL)
                injected["worker"] += 1
            else:
                os.kill(proc.pid, signal.SIGKILL)  # the driver only: its workers must notice and exit
                proc.wait()
                injected["driver"] += 1
                injected["restarts"] += 1
                proc = _start(_command(suite, store, workers), log)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m o3bench.bench.soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--kills", type=int, default=5, help="SIGKILLs injected per round")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=300, help="gradient steps per cell")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill schedule")
    ap.add_argument("--work", default="runs/soak", help="folder for the dataset, the reference and the rounds")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.kills < 0 or args.workers < 1 or args.steps < 1:
        ap.error("--rounds, --workers and --steps must be >= 1, --kills >= 0")
    work = Path(args.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    suite = write_grid(work, args.steps)
    rng = random.Random(args.seed)
    t0 = time.time()
    with open(work / "soak.log", "a") as log:
        ref_store = work / "reference" / "o3bench.sqlite"
        if not ref_store.exists():
            done = subprocess.run(_command(suite, ref_store, args.workers), cwd=REPO, stdout=subprocess.DEVNULL,
                                  stderr=log, env={**os.environ, "PYTHONPATH": str(REPO)})
            if done.returncode != 0:
                print(f"soak: the reference run failed (rc {done.returncode}); see {work / 'soak.log'}", file=sys.stderr)
                return 1
        reference = store_cells(ref_store)
        ref_seconds = time.time() - t0
        rounds = []
        for i in range(args.rounds):
            store = work / f"round-{i}" / "o3bench.sqlite"
            if store.parent.exists():
                import shutil

                shutil.rmtree(store.parent)
            t_round = time.time()
            # Gaps of ref/K on average: the K kills fall within about one uninterrupted run's time, so a
            # round makes them all rather than finishing first.
            window = max(1.0, 2 * ref_seconds / max(1, args.kills))
            injected = soak_round(suite, store, args.workers, args.kills, rng, window, log)
            result = {"round": i, **injected, **compare(reference, store), "seconds": round(time.time() - t_round, 1)}
            rounds.append(result)
            print(json.dumps(result), file=sys.stderr, flush=True)
    total = {k: sum(r[k] for r in rounds) for k in ("worker", "driver", "restarts", "cells_checked", "lost",
                                                     "duplicated", "different", "resumed_mid_training")}
    summary = {"rounds": len(rounds), "faults_injected": total["worker"] + total["driver"],
               "worker_kills": total["worker"], "driver_kills": total["driver"], "restarts": total["restarts"],
               "cells_checked": total["cells_checked"], "lost": total["lost"], "duplicated": total["duplicated"],
               "different": total["different"], "resumed_mid_training": total["resumed_mid_training"],
               "leftover_files": sum(len(r["leftover_files"]) for r in rounds),
               "seconds": round(time.time() - t0, 1), "reference_seconds": round(ref_seconds, 1)}
    print(json.dumps(summary, indent=1))
    failed = summary["lost"] or summary["duplicated"] or summary["different"] or summary["leftover_files"]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
