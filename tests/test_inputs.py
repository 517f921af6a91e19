"""Inputs that used to give silently wrong results are refused before anything runs (issue #22's
(d)-(f), (h)): suite values of the wrong shape, names that match nothing, option values of the
wrong type or range, negative or repeated seeds."""

from __future__ import annotations

import pytest

from o3bench import algorithms
from o3bench.algorithms.base import make_config
from o3bench.bench import suites
from o3bench.bench.cli import main


def _suite(tmp_path, body: str):
    path = tmp_path / "s.toml"
    path.write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\n' + body)
    return path


@pytest.mark.parametrize("body, needle", [
    ('cost_limits = "10"\nseeds = [10]\n', "cost_limits must be a non-empty list of numbers"),
    ('cost_limits = [10]\nseeds = "10"\n', "seeds must be a non-empty list of whole numbers"),
    ('cost_limits = [10]\nseeds = [1.5]\n', "seeds must be"),
    ('cost_limits = [true]\nseeds = [10]\n', "cost_limits must be"),
    ('cost_limits = [10]\nseeds = [-1]\n', "seeds must be in 0..99999"),
    ('cost_limits = [10, 10]\nseeds = [10]\n', "must not repeat"),
    ('cost_limits = [10]\nseeds = [10]\nepisodes = "20"\n', "episodes must be a whole number"),
    ('cost_limits = [10]\nseeds = [10]\ncheckpoint_every = 0\n', "checkpoint_every must be"),
    ('cost_limits = [10]\nseeds = [10]\nmetrics_every = -1\n', "metrics_every must be a whole number >= 0"),
    ('cost_limits = [10]\nseeds = [10]\neval_batch = 0\n', "eval_batch must be a whole number >= 1"),
    ('cost_limits = [10]\nseeds = [10]\ndataset_seed = 999\n', "dataset_seed must be a whole number in 0..998"),
    ('cost_limits = [10]\nseeds = [10]\ndataset_seed = -1\n', "dataset_seed must be a whole number in 0..998"),
    ('cost_limits = [10]\nseeds = [10]\nprecision = "fp16"\n', "precision 'fp16' is not one of float32, bf16"),
    ('cost_limits = [10]\nseeds = [10]\n[algorithm_config.bc_alll]\ntotal_steps = 5\n', "did you mean 'bc_all'"),
    ('cost_limits = [10]\nseeds = [10]\n[dataset]\nBallrun = "quick"\n', "BallRun"),
])
def test_suite_values_of_the_wrong_shape_are_refused(tmp_path, body, needle):
    with pytest.raises(ValueError, match="suite file") as err:
        suites.load(str(_suite(tmp_path, body)))
    assert needle in str(err.value)


def test_a_well_formed_suite_still_loads(tmp_path):
    s = suites.load(str(_suite(tmp_path, 'cost_limits = [5, 10.5]\nseeds = [0, 10]\n[algorithm_config.bc_all]\nlr = 1\n')))
    assert s.cost_limits == [5.0, 10.5] and s.seeds == [0, 10]
    for name in suites.available():  # every shipped suite passes the checks
        suites.load(name)


@pytest.mark.parametrize("option, value, needle", [
    ("state_norm", "no", "true or false"),
    ("total_steps", True, "whole number"),
    ("total_steps", 3.7, "whole number"),
    ("lr", float("nan"), "not NaN"),
    ("lr", -1.0, "learning rate >= 0"),
    ("lr", float("inf"), "learning rate >= 0"),
    ("hidden", 0, "layer width >= 1"),
    ("gamma", 5.0, "gamma must be in [0, 1)"),
    ("gamma", 1.0, "gamma must be in [0, 1)"),
])
def test_option_values_are_checked_against_their_type_and_range(option, value, needle):
    with pytest.raises(ValueError) as err:
        make_config(algorithms.get("bc_all").Config, {option: value})
    assert needle in str(err.value)


def test_numbers_become_floats_and_text_options_keep_numbers_as_text():
    cfg = make_config(algorithms.get("bc_all").Config, {"lr": 1, "state_norm": True})
    assert cfg.lr == 1.0 and isinstance(cfg.lr, float) and cfg.state_norm is True
    assert make_config(algorithms.get("o3srl").Config, {"eta": 0.5}).eta == "0.5"


@pytest.mark.parametrize("argv, needle", [
    (["--dataset", "Ballrun=quick"], "did you mean 'BallRun'"),
    (["--seeds", "-1"], "seeds must be in 0..99999"),
    (["--seeds", "10,10"], "must not repeat"),
    (["--set", "bc_all.state_norm=no"], "true or false"),
    (["--set", "bc_all.total_steps=3.7"], "whole number"),
])
def test_cli_refuses_before_anything_runs(tmp_path, capsys, argv, needle):
    store = tmp_path / "o3bench.sqlite"
    rc = main(["run", "--tasks", "BallRun", "--algorithms", "bc_all", "--store", str(store), *argv])
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert not store.exists()


def test_no_dataset_rollout_shares_an_env_seed_with_an_evaluation_episode(capsys):
    """A rollout's env seed is ``dataset_seed * EPISODE_SEED_STRIDE + i``; every evaluation episode's is
    at least EVAL_SEED_BASE. With the largest accepted dataset seed and the largest build of any task,
    the two ranges stay apart; a dataset seed past the range is refused before any rollout."""
    from o3bench import tasks
    from o3bench.bench.evaluate import EVAL_SEED_BASE, eval_seed
    from o3bench.tasks.datasets import builder

    most = max(int(-(-prof.oversample * (prof.n_traj or spec.dsrl_n_traj or builder.NO_DSRL_FILE_N_TRAJ) // 1))
               for prof in builder.PROFILES.values() for spec in tasks.all_specs())
    assert builder.MAX_DATASET_SEED * builder.EPISODE_SEED_STRIDE + most <= EVAL_SEED_BASE == eval_seed(0, 0)
    for seed in (builder.MAX_DATASET_SEED + 1, -1, 1.0):
        with pytest.raises(ValueError, match="a dataset seed must be a whole number in 0..998"):
            builder.build("BallRun", "quick", seed, zoo_dir="/nonexistent")
    assert main(["data", "build", "BallRun", "--seed", "5000"]) == 2
    assert "dataset seed must be a whole number in 0..998" in capsys.readouterr().err


def test_a_per_task_value_that_breaks_a_config_is_refused_before_the_run(tmp_path, monkeypatch):
    """The upfront check resolves each algorithm's config on every task, per-task values included."""
    from o3bench.bench.grid import GridError, build_cells

    monkeypatch.setattr(algorithms.get("bc_all"), "task_defaults", {"CarRun": {"batch_size": 0}})
    suite = _suite(tmp_path, 'cost_limits = [10]\nseeds = [10, 20]\n')
    suite.write_text(suite.read_text().replace('tasks = ["BallRun"]', 'tasks = ["BallRun", "CarRun"]'))
    with pytest.raises(GridError, match="batch_size"):
        build_cells(str(suite))
