"""The store, the grid and the cell key: which cells run again, which share a key or a checkpoint."""

from __future__ import annotations

import pytest

from o3bench.bench.cell import Cell, run_cell
from o3bench.bench.evaluate import eval_seed
from o3bench.bench.runner import pending, run_grid
from o3bench.bench.store import Store, record_key
from o3bench.tasks.spec import normalized_cost


def _cell(**kw) -> Cell:
    base = dict(algorithm="bc_all", task="BallRun", cost_limit=10.0, seed=1, config={"total_steps": 5})
    return Cell(**{**base, **kw})


def _record(cell: Cell, status: str, **kw) -> dict:
    a, t, c, s, h = cell.key
    return {"algorithm": a, "task": t, "cost_limit": c, "seed": s, "config_hash": h, "status": status, **kw}


def test_a_failed_cell_is_pending_again_and_a_finished_one_is_not(tmp_path):
    failed, done, fresh = _cell(seed=1), _cell(seed=2), _cell(seed=3)
    with Store(tmp_path / "s.sqlite") as store:
        store.put(_record(failed, "failed", failure="boom"))
        store.put(_record(done, "ok", normalized_reward=0.5, normalized_cost=0.5))
        assert pending([failed, done, fresh], store) == [failed, fresh]
        assert store.finished_keys() == {done.key}
        store.put(_record(failed, "ok", normalized_reward=0.1, normalized_cost=0.1))  # the retry succeeds
        assert pending([failed, done, fresh], store) == [fresh]


def test_a_new_config_of_a_finished_cell_is_pending(tmp_path):
    done, changed = _cell(), _cell(config={"total_steps": 6})
    with Store(tmp_path / "s.sqlite") as store:
        store.put(_record(done, "ok", normalized_reward=0.5, normalized_cost=0.5))
        assert pending([done, changed], store) == [changed]


def test_a_finished_cell_at_a_fractional_limit_is_not_pending(tmp_path):
    cell = _cell(cost_limit=2.5)
    with Store(tmp_path / "s.sqlite") as store:
        store.put(_record(cell, "ok", normalized_reward=0.5, normalized_cost=0.5))
        assert record_key(store.records()[0]) == cell.key
        assert pending([cell], store) == []


def test_records_are_read_back_as_written_and_failed_ones_apart(tmp_path):
    ok, bad = _cell(seed=1), _cell(seed=2)
    with Store(tmp_path / "s.sqlite") as store:
        store.put(_record(ok, "ok", normalized_reward=0.25, normalized_cost=0.75, mean_cost=7.5))
        store.put(_record(bad, "failed", failure="boom"))
        assert [r["seed"] for r in store.records()] == [1]
        assert store.records()[0]["normalized_cost"] == 0.75 and store.records()[0]["mean_cost"] == 7.5
        assert [r["seed"] for r in store.records("failed")] == [2]
        assert store.count() == 2


@pytest.mark.parametrize("change", [{"dataset": "full"}, {"dataset": "/tmp/other.hdf5"}, {"dataset_seed": 1},
                                    {"dataset_filters": {"density": 0.5}}, {"episodes": 10},
                                    {"config": {"total_steps": 6}}, {"config": {"total_steps": 5, "lr": 1e-4}}])
def test_cells_differing_only_in_setup_or_config_have_different_keys(change):
    a, b = _cell(), _cell(**change)
    assert a.key != b.key and a.config_hash != b.config_hash


def test_the_key_ignores_what_does_not_change_the_numbers():
    a = _cell(config={"total_steps": 5})
    assert a.key == _cell(config={"total_steps": 5}, suite="other", variant="x", checkpoint_every=7).key
    assert a.key == _cell(config={"total_steps": 5, "lr": 1e-3}).key  # lr 1e-3 is the default
    assert a.key == ("bc_all", "BallRun", 10.0, 1, a.config_hash)
    f1 = _cell(dataset_filters={"density": 0.5, "epsilon": 1.0})
    f2 = _cell(dataset_filters={"epsilon": 1.0, "density": 0.5})
    assert f1.key == f2.key


def test_checkpoints_are_shared_exactly_where_training_is_the_same():
    # The number of evaluation episodes does not change training: one checkpoint.
    assert _cell(episodes=5).checkpoint_name() == _cell(episodes=20).checkpoint_name()
    # The dataset, its seed, its filters and the config do.
    for change in ({"dataset": "full"}, {"dataset_seed": 1}, {"dataset_filters": {"density": 0.5}},
                   {"config": {"total_steps": 6}}, {"seed": 2}):
        assert _cell(**change).checkpoint_name() != _cell().checkpoint_name(), change
    # BC-All does not train on the limit (one checkpoint for every limit); BC-Safe does.
    assert _cell(cost_limit=10.0).checkpoint_name() == _cell(cost_limit=20.0).checkpoint_name()
    safe10, safe20 = _cell(algorithm="bc_safe", cost_limit=10.0), _cell(algorithm="bc_safe", cost_limit=20.0)
    assert safe10.checkpoint_name() != safe20.checkpoint_name()


def test_a_cell_evaluates_its_own_seed_and_limit(tmp_path, tiny_datasets):
    cell = Cell("bc_safe", "BallRun", 20.0, 3, {"total_steps": 5, "hidden": 16, "batch_size": 32}, episodes=2,
                dataset=tiny_datasets["BallRun"], dataset_seed=4)
    rec = run_cell(cell, tmp_path / "ck", log=lambda m: None)
    assert rec["status"] == "ok", rec.get("failure")
    ev = rec["evaluation"]
    assert ev["episode_seeds"] == [eval_seed(3, 0), eval_seed(3, 1)] == [1_000_030_000, 1_000_030_001]
    assert ev["cost_limit"] == 20.0 and rec["cost_limit"] == 20.0
    assert rec["normalized_cost"] == normalized_cost(ev["mean_cost"], 20.0)
    assert rec["mean_cost"] == sum(ev["costs"]) / 2 and rec["mean_return"] == sum(ev["returns"]) / 2
    assert rec["safe"] == (rec["normalized_cost"] <= 1.0)
    assert rec["checkpoint"]["step"] == rec["run"]["gradient_steps"] == 5
    assert record_key(rec) == cell.key


def test_a_cell_filters_its_dataset_at_its_own_limit(tmp_path, tiny_datasets):
    """The epsilon filter reads the cost limit: two limits keep different data."""
    kept = {}
    for limit in (5.0, 60.0):
        cell = Cell("bc_all", "BallRun", limit, 0, {"total_steps": 2, "hidden": 16, "batch_size": 16}, episodes=1,
                    dataset=tiny_datasets["BallRun"], dataset_filters={"epsilon": 1e9})
        rec = run_cell(cell, tmp_path / "ck", log=lambda m: None)
        assert rec["status"] == "ok", rec.get("failure")
        kept[limit] = rec["dataset"]["n_traj"]
    # epsilon > 0 drops every safe trajectory: the larger limit has more safe ones to drop.
    assert kept[60.0] < kept[5.0]


def test_the_grid_reports_what_it_skipped_ran_and_failed(tmp_path, tiny_datasets):
    ok = Cell("bc_all", "BallRun", 10.0, 0, {"total_steps": 2, "hidden": 16, "batch_size": 16}, episodes=1,
              dataset=tiny_datasets["BallRun"])
    bad = Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 2}, episodes=1, dataset=str(tmp_path / "missing.hdf5"))
    with Store(tmp_path / "s.sqlite") as store:
        first = run_grid([ok, bad], store, tmp_path / "ck", log=lambda m: None)
        assert first == {"cells": 2, "skipped": 0, "ok": 1, "failed": 1, "trainings": 1}
        again = run_grid([ok, bad], store, tmp_path / "ck", log=lambda m: None)
        assert again == {"cells": 2, "skipped": 1, "ok": 0, "failed": 1, "trainings": 0}


def test_a_failed_record_never_overwrites_an_ok_row_another_writer_just_stored(tmp_path):
    """Two writers on one store: writer B stores the cell as ok while writer A is about to store it
    as failed (injected at A's write statement). The ok row must survive."""
    from o3bench.bench.store import Store

    path = tmp_path / "o3bench.sqlite"
    a, b = Store(path), Store(path)
    base = {"algorithm": "bc_all", "task": "BallRun", "cost_limit": 10.0, "seed": 1, "config_hash": "h"}
    fired = []

    def other_writer_finishes_first(statement: str) -> None:
        if statement.lstrip().upper().startswith("INSERT") and not fired:
            fired.append(statement)
            assert b.put({**base, "status": "ok", "normalized_reward": 0.5, "normalized_cost": 0.5})

    a.db.set_trace_callback(other_writer_finishes_first)
    assert a.put({**base, "status": "failed", "failure": "boom"}) is False
    a.db.set_trace_callback(None)
    assert fired
    assert [r["status"] for r in Store(path).records(status=None)] == ["ok"]
    assert a.put({**base, "status": "ok", "normalized_reward": 0.9, "normalized_cost": 0.5}) is False  # an ok row is never replaced
    assert Store(path).records()[0]["normalized_reward"] == 0.5
