"""Shared fixtures: tiny datasets built once per session from the committed zoo."""

from __future__ import annotations

import os

import pytest

import tasks
from tasks.datasets import builder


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
