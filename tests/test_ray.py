"""The grid on Ray (`o3bench run --backend ray`, bench/ray_backend.py): the same cells and numbers as
the local pool, a Ray worker killed mid-cell retried from its checkpoint, datasets shipped to the
workers by sha256, and the refusals (Ray missing, a checkpoint dir the nodes cannot read).

One local Ray instance serves the module (`ray.init` takes about 7 s on 2 cores). Its workers see a
dataset cache of their own (`O3BENCH_DATA`), empty at the start, as a node of a cluster would: every
dataset they train on is the driver's file, shipped through the object store."""

from __future__ import annotations

import os
import signal
import sqlite3
import sys
import threading
import time
from pathlib import Path

import pytest

from o3bench.bench import ray_backend
from o3bench.bench.cell import Cell
from o3bench.bench.cli import main
from o3bench.bench.runner import run_grid
from o3bench.bench.store import Store
from reliability.test_faults import holder_of
from o3bench.tasks.datasets import builder
from o3bench.tasks.datasets.io import file_sha256

REPO = Path(__file__).resolve().parents[1]
TINY = builder.Profile("quick", n_traj=30, oversample=1.5, noise_levels=(0.0, 1.0))


@pytest.fixture(scope="module")
def data_dirs(tmp_path_factory):
    """The driver's dataset cache holding a tiny BallRun "quick" build, and the workers' own, empty."""
    driver, workers = tmp_path_factory.mktemp("driver-data"), tmp_path_factory.mktemp("worker-data")
    old = os.environ.get("O3BENCH_DATA")
    os.environ["O3BENCH_DATA"] = str(driver)
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(builder.PROFILES, "quick", TINY)
        builder.build("BallRun", "quick", seed=0)
    yield driver, workers
    os.environ["O3BENCH_DATA"] = old or ""
    if old is None:
        os.environ.pop("O3BENCH_DATA")


@pytest.fixture(scope="module")
def ray_instance(data_dirs):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING",
             runtime_env={"env_vars": {"PYTHONPATH": str(REPO), "O3BENCH_DATA": str(data_dirs[1])}})
    yield ray
    ray.shutdown()


def _suite(tmp_path: Path) -> Path:
    path = tmp_path / "suite.toml"
    path.write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all", "bc_safe"]\ncost_limits = [5, 10]\nseeds = [1]\n'
                    'episodes = 2\ncheckpoint_every = 100\n'
                    '[algorithm_config.bc_all]\ntotal_steps = 200\nhidden = 32\n'
                    '[algorithm_config.bc_safe]\ntotal_steps = 200\nhidden = 32\n')
    return path


def _by_key(store: Path) -> dict:
    with Store(store) as s:
        return {(r["algorithm"], r["cost_limit"], r["seed"], r["config_hash"]): r for r in s.records(status=None)}


def _numbers(r: dict) -> dict:
    """A record without what differs between two equal runs (timings, dates, hosts, paths)."""
    return {"status": r["status"], "returns": r["evaluation"]["returns"], "costs": r["evaluation"]["costs"],
            "reward": r["normalized_reward"], "cost": r["normalized_cost"], "checkpoint": r["checkpoint"],
            "training": r["training"], "steps": r["run"]["steps_this_run"], "data": r["dataset"]["file_sha256"]}


def test_a_tiny_grid_through_ray_stores_what_the_local_pool_stores(tmp_path, ray_instance, data_dirs):
    suite = _suite(tmp_path)
    assert main(["run", "--suite", str(suite), "--store", str(tmp_path / "local" / "s.sqlite"), "--workers", "2"]) == 0
    assert main(["run", "--suite", str(suite), "--store", str(tmp_path / "ray" / "s.sqlite"), "--backend", "ray"]) == 0
    local, on_ray = _by_key(tmp_path / "local" / "s.sqlite"), _by_key(tmp_path / "ray" / "s.sqlite")
    assert len(on_ray) == 4 and set(on_ray) == set(local)
    assert {k: _numbers(r) for k, r in on_ray.items()} == {k: _numbers(r) for k, r in local.items()}
    # Train once, evaluate at every limit, kept on Ray: BC-All's second limit only evaluated.
    assert sorted(r["training"]["trained"] for r in on_ray.values()) == [False, True, True, True]
    # The workers trained on the driver's file, shipped into their own cache by its sha256.
    shipped = data_dirs[1] / "datasets" / "BallRun-quick-s0.hdf5"
    assert file_sha256(shipped) == file_sha256(data_dirs[0] / "datasets" / "BallRun-quick-s0.hdf5")
    # Rerun: every cell is in the store, nothing is submitted.
    assert main(["run", "--suite", str(suite), "--store", str(tmp_path / "ray" / "s.sqlite"), "--backend", "ray"]) == 0
    assert _by_key(tmp_path / "ray" / "s.sqlite") == on_ray


def _kill_once_checkpointed(ckpt_dir: Path, cell: Cell, deadline: float, killed: list) -> None:
    lock, ckpt = ckpt_dir / (cell.checkpoint_name() + ".lock"), ckpt_dir / cell.checkpoint_name()
    while not killed and time.time() < deadline:
        pid = holder_of(lock)
        if pid is not None and pid != os.getpid() and ckpt.exists():
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        time.sleep(0.05)


def test_a_ray_worker_killed_mid_cell_is_retried_from_its_checkpoint_to_the_same_numbers(tmp_path, ray_instance):
    config = {"total_steps": 3000, "hidden": 32}
    victim = Cell("bc_safe", "BallRun", 10.0, 1, config, episodes=2, checkpoint_every=100)
    broken = Cell("o3srl", "BallRun", 10.0, 2, {"total_steps": 50, "hidden": 32, "lr": 1e30}, episodes=2)  # NaN loss
    cells = [victim, broken]
    ckpt = tmp_path / "ck"
    killed: list = []
    killer = threading.Thread(target=_kill_once_checkpointed, args=(ckpt, victim, time.time() + 400, killed),
                              daemon=True)
    killer.start()
    options = ray_backend.RayOptions()
    with Store(tmp_path / "s.sqlite") as store:
        summary = run_grid(cells, store, ckpt, log=lambda m: None, make_pool=lambda: ray_backend.RayPool(
            ray_instance, options, ckpt, ray_backend.put_datasets(ray_instance, cells)))
    killer.join(5)
    assert len(killed) == 1, "the Ray worker was never caught training"
    assert summary == {"cells": 2, "skipped": 0, "ok": 1, "failed": 1, "trainings": 1}
    rows = sqlite3.connect(tmp_path / "s.sqlite").execute("SELECT seed, status, record FROM results").fetchall()
    assert sorted((s, st) for s, st, _ in rows) == [(1, "ok"), (2, "failed")]  # every cell exactly once
    records = {r["seed"]: r for r in Store(tmp_path / "s.sqlite").records(status=None)}
    assert records[1]["checkpoint"]["resumed_from"] > 0  # Ray's retry resumed the killed attempt's checkpoint
    assert "non-finite loss" in records[2]["failure"]
    with Store(tmp_path / "straight.sqlite") as store:
        run_grid([victim], store, tmp_path / "straight", log=lambda m: None)
        straight = store.records()[0]
    assert records[1]["evaluation"]["returns"] == straight["evaluation"]["returns"]
    assert records[1]["evaluation"]["costs"] == straight["evaluation"]["costs"]
    assert not list(ckpt.glob("*.partial")) and not list(ckpt.glob("*.lock"))


def test_a_checkpoint_dir_a_node_cannot_read_is_refused_before_anything_runs(tmp_path, ray_instance, monkeypatch,
                                                                                capsys):
    """One machine has no unshared disk; the driver writing its marker where no node looks (its own
    local disk, as it were) stands in for one."""
    local_disk = tmp_path / "driver-only"

    def write_on_the_drivers_disk(checkpoint_dir: Path, token: str) -> Path:
        (local_disk / checkpoint_dir.name).mkdir(parents=True)
        (local_disk / checkpoint_dir.name / f"{ray_backend.MARKER_PREFIX}{token}").write_text(token)
        return checkpoint_dir / f"{ray_backend.MARKER_PREFIX}{token}"

    monkeypatch.setattr(ray_backend, "_write_marker", write_on_the_drivers_disk)
    store = tmp_path / "s.sqlite"
    code = main(["run", "--suite", str(_suite(tmp_path)), "--store", str(store), "--backend", "ray",
                 "--checkpoint-dir", str(tmp_path / "ck")])
    err = capsys.readouterr().err
    assert code == 2
    assert "--checkpoint-dir" in err and "not shared with every Ray node" in err and "every node mounts" in err
    assert not store.exists()


def test_a_shared_checkpoint_dir_passes_and_leaves_no_marker(tmp_path, ray_instance):
    ray_backend.check_shared_checkpoint_dir(ray_instance, tmp_path / "ck")
    assert list((tmp_path / "ck").iterdir()) == []


def test_resources_no_node_offers_are_refused(tmp_path, ray_instance, capsys):
    code = main(["run", "--suite", str(_suite(tmp_path)), "--store", str(tmp_path / "s.sqlite"), "--backend", "ray",
                 "--ray-cpus", "64"])
    assert code == 2 and "no Ray node offers --ray-cpus 64" in capsys.readouterr().err
    assert not (tmp_path / "s.sqlite").exists()


def test_backend_ray_without_ray_installed_gives_the_install_hint(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    code = main(["run", "--store", str(tmp_path / "s.sqlite"), "--backend", "ray", "--dry-run", "--no-probe"])
    err = capsys.readouterr().err
    assert code == 2 and "pip install 'o3bench[ray]'" in err
    assert not (tmp_path / "s.sqlite").exists()


@pytest.mark.parametrize("args, message", [
    (["--address", "auto"], "--address is an option of the Ray backend"),
    (["--ray-gpus", "0.5"], "--ray-gpus is an option of the Ray backend"),
    (["--backend", "ray", "--ray-cpus", "0"], "--ray-cpus must be > 0"),
    (["--backend", "ray", "--ray-gpus", "-0.5"], "--ray-gpus must be >= 0"),
    (["--backend", "ray", "--ray-max-retries", "-1"], "--ray-max-retries must be >= 0"),
])
def test_bad_ray_options_are_refused(tmp_path, capsys, args, message):
    pytest.importorskip("ray")
    # --dry-run: were an option let through, the run would only list its cells (exit 0), not train them.
    assert main(["run", "--store", str(tmp_path / "s.sqlite"), "--dry-run", "--no-probe", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s.sqlite").exists()


def _cell(source: str) -> Cell:
    return Cell("bc_safe", "BallRun", 10.0, 1, dataset=source)


def test_a_node_missing_the_dataset_gets_the_drivers_bytes_checked(tmp_path, monkeypatch):
    monkeypatch.setenv("O3BENCH_DATA", str(tmp_path / "node"))
    data = b"the driver's file"
    sha = __import__("hashlib").sha256(data).hexdigest()
    path = ray_backend.ensure_dataset(_cell("quick"), sha, lambda: data)
    assert path == tmp_path / "node" / "datasets" / "BallRun-quick-s0.hdf5" and path.read_bytes() == data
    assert ray_backend.ensure_dataset(_cell("quick"), sha, lambda: pytest.fail("fetched a file it had")) == path
    path.write_bytes(b"an older build")  # a stale cache entry is replaced by the driver's
    assert ray_backend.ensure_dataset(_cell("quick"), sha, lambda: data).read_bytes() == data
    with pytest.raises(ray_backend.DatasetShipError, match="arrived with another sha256"):
        ray_backend.ensure_dataset(_cell("quick"), "0" * 64, lambda: data)


def test_a_users_file_that_differs_from_the_drivers_is_refused_and_kept(tmp_path):
    mine = tmp_path / "mine.hdf5"
    mine.write_bytes(b"this node's own file")
    with pytest.raises(ray_backend.DatasetShipError, match="holds another file than the driver's"):
        ray_backend.ensure_dataset(_cell(str(mine)), "0" * 64, lambda: b"the driver's")
    assert mine.read_bytes() == b"this node's own file"
