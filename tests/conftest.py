"""Shared fixtures: tiny datasets built once per session from the committed zoo."""

from __future__ import annotations

import os

import numpy as np
import pytest

from o3bench import tasks
from o3bench.algorithms.core.sampling import TransitionData
from o3bench.tasks.datasets import builder


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """One intra-op thread, as the grid's workers use: the tests' networks are tiny, and two spinning
    threads per process on a loaded 2-core machine slow every test many times over."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Keep test builds out of the user's cache."""
    old = os.environ.get("O3BENCH_DATA")
    os.environ["O3BENCH_DATA"] = str(tmp_path_factory.mktemp("o3bench-data"))
    yield
    if old is None:
        os.environ.pop("O3BENCH_DATA", None)
    else:
        os.environ["O3BENCH_DATA"] = old


@pytest.fixture(scope="session")
def tiny_datasets(tmp_path_factory) -> dict[str, str]:
    """BallRun and BallCircle datasets of 30 trajectories each (seconds to build)."""
    out = tmp_path_factory.mktemp("tiny-datasets")
    tiny = builder.Profile("quick", n_traj=30, oversample=1.5, noise_levels=(0.0, 1.0))
    paths = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(builder.PROFILES, "quick", tiny)
        for task in ("BallRun", "BallCircle"):
            paths[task] = str(builder.build(task, "quick", seed=0, out=out / f"{task}-tiny.hdf5"))
    return paths


@pytest.fixture
def make_env():
    """tasks.make, closing every env the test opened."""
    opened = []

    def _make(task_id, **kwargs):
        env = tasks.make(task_id, **kwargs)
        opened.append(env)
        return env

    yield _make
    for env in opened:
        env.close()


def synthetic_data(n=2000, obs_dim=4, act_dim=2, cost=1.0, seed=0, episode=50) -> TransitionData:
    """Random states and actions, reward obs0 + act0, a constant step cost, episodes of ``episode``."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    rew = (obs[:, 0] + act[:, 0]).astype(np.float32)
    costs = np.full(n, cost, dtype=np.float32)
    nxt = np.roll(obs, -1, axis=0)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[episode - 1::episode] = True
    return TransitionData(obs, act, rew, costs, nxt, np.zeros(n, dtype=bool), timeouts)


def train_o3srl(overrides: dict, cost_limit: float, steps: int, data=None, seed: int = 0):
    """A small O3SRL (hidden 32, batch 64) trained ``steps`` gradient steps on synthetic data."""
    import torch

    from o3bench import algorithms
    from o3bench.algorithms.base import TaskContext, make_config

    cls = algorithms.get("o3srl")
    cfg = make_config(cls.Config, {"total_steps": steps, "hidden": 32, "batch_size": 64, **overrides})
    algo = cls(cfg, TaskContext("Synthetic", 4, 2, 50, cost_limit), seed)
    data = algo.prepare(data if data is not None else synthetic_data())
    gen = torch.Generator().manual_seed(seed + 1)
    for _ in range(steps):
        algo.update(data.sample(cfg.batch_size, gen))
    return algo
