"""Train once, evaluate at every cost limit: the grid's training groups.

A method whose model does not depend on the limit (BC-All here; CAPS) is trained once per (task,
seed, config, dataset setup) and that one checkpoint is evaluated at every limit; a dataset filter
that reads the limit makes training per limit again; no two processes ever write one checkpoint.
"""

from __future__ import annotations

import pytest

from o3bench.bench.cell import Cell, _save_checkpoint, checkpoint_is_final, limit_text, run_cell
from o3bench.bench.runner import run_grid, training_groups
from o3bench.bench.store import Store

STEPS = 3000  # long enough (seconds) that two workers training one checkpoint overlap for certain


def _cells(datasets, limits, algorithm="bc_all", steps=STEPS, **kw) -> list[Cell]:
    config = {"total_steps": steps, "hidden": 64, "batch_size": 64}
    return [Cell(algorithm, "BallRun", float(k), 0, config, episodes=1, dataset=datasets["BallRun"],
                 checkpoint_every=500, **kw) for k in limits]


def test_two_workers_and_three_limits_train_one_model_and_write_three_records(tmp_path, tiny_datasets):
    cells = _cells(tiny_datasets, (5.0, 10.0, 20.0))
    assert [len(g) for g in training_groups(cells)] == [3]
    ckpt = tmp_path / "ck"
    with Store(tmp_path / "s.sqlite") as store:
        summary = run_grid(cells, store, ckpt, workers=2, log=lambda m: None)
        records = store.records(status=None)
    assert summary["ok"] == 3 and summary["failed"] == 0
    assert sorted(r["cost_limit"] for r in records) == [5.0, 10.0, 20.0]
    assert all(r["status"] == "ok" for r in records)
    # One training: the gradient steps of all three records add up to one run's.
    assert sum(r["run"]["steps_this_run"] for r in records) == STEPS
    assert [r["training"]["trained"] for r in records].count(True) == 1 == summary["trainings"]
    # One checkpoint file, the one every record names.
    files = sorted(p.name for p in ckpt.iterdir())
    assert len(files) == 1 and files[0].endswith(".pt") and "-kany-" in files[0]
    assert {r["training"]["checkpoint"] for r in records} == {r["checkpoint"]["file"] for r in records} == {files[0]}
    assert all(r["training"]["shared"] for r in records)
    # Each record is the evaluation at its own limit, of the same final model.
    for r in records:
        assert r["evaluation"]["cost_limit"] == r["cost_limit"]
        assert r["checkpoint"]["step"] == STEPS
    assert len({tuple(r["evaluation"]["returns"]) for r in records}) == 1  # same policy, same episode seeds


def test_a_later_sweep_over_more_limits_costs_only_evaluations(tmp_path, tiny_datasets):
    ckpt = tmp_path / "ck"
    with Store(tmp_path / "s.sqlite") as store:
        run_grid(_cells(tiny_datasets, (10.0,), steps=50), store, ckpt, log=lambda m: None)
        before = sorted(p.name for p in ckpt.iterdir())
        mtime = (ckpt / before[0]).stat().st_mtime_ns
        summary = run_grid(_cells(tiny_datasets, (5.0, 10.0, 20.0, 40.0, 80.0), steps=50), store, ckpt, workers=2,
                           log=lambda m: None)
        records = {r["cost_limit"]: r for r in store.records()}
    assert summary == {"cells": 5, "skipped": 1, "ok": 4, "failed": 0, "trainings": 0}
    assert sorted(p.name for p in ckpt.iterdir()) == before and (ckpt / before[0]).stat().st_mtime_ns == mtime
    assert sorted(records) == [5.0, 10.0, 20.0, 40.0, 80.0]
    for k in (5.0, 20.0, 40.0, 80.0):
        assert records[k]["run"]["steps_this_run"] == 0 and not records[k]["training"]["trained"]
        assert records[k]["checkpoint"]["resumed_from"] == 50


def test_a_filter_that_reads_the_limit_trains_one_model_per_limit(tmp_path, tiny_datasets):
    cells = _cells(tiny_datasets, (5.0, 60.0), steps=20, dataset_filters={"epsilon": 1e9})
    assert cells[0].limit_in_training() and len(training_groups(cells)) == 2
    ckpt = tmp_path / "ck"
    with Store(tmp_path / "s.sqlite") as store:
        summary = run_grid(cells, store, ckpt, log=lambda m: None)
        records = {r["cost_limit"]: r for r in store.records()}
    assert summary["trainings"] == 2
    assert len(list(ckpt.glob("*.pt"))) == 2
    assert records[5.0]["checkpoint"]["file"] != records[60.0]["checkpoint"]["file"]
    assert all(r["run"]["steps_this_run"] == 20 for r in records.values())
    # Each model saw its own limit's data (epsilon drops the safe trajectories: more at 60 than at 5).
    assert records[60.0]["dataset"]["n_traj"] < records[5.0]["dataset"]["n_traj"]
    # A filter that does not read the limit keeps the training shared.
    assert not _cells(tiny_datasets, (5.0,), dataset_filters={"density": 0.5})[0].limit_in_training()


def test_limits_that_print_alike_get_checkpoints_of_their_own():
    a, b = (Cell("bc_safe", "BallRun", k, 0, {"total_steps": 5}) for k in (10.0, 10.000001))
    assert f"{a.cost_limit:g}" == f"{b.cost_limit:g}"  # the old :g names collided
    assert a.checkpoint_name() != b.checkpoint_name()
    assert "-k10-" in a.checkpoint_name() and "-k10.000001-" in b.checkpoint_name()
    for k in (0.0, 0.1, 1e-7, 2.5, 10.0, 10.000001, 1 / 3, 123456789.0):
        assert float(limit_text(k)) == k


def test_an_evaluate_only_cell_never_trains_or_writes(tmp_path, tiny_datasets):
    cell = _cells(tiny_datasets, (10.0,), steps=5)[0]
    rec = run_cell(cell, tmp_path / "ck", log=lambda m: None, evaluate_only=True)
    assert rec["status"] == "failed" and "final checkpoint" in rec["failure"]
    assert list((tmp_path / "ck").iterdir()) == []


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_shared_training_fails_every_limit_with_its_reason(tmp_path, workers):
    cells = _cells({"BallRun": str(tmp_path / "missing.hdf5")}, (5.0, 10.0, 20.0), steps=5)
    with Store(tmp_path / "s.sqlite") as store:
        summary = run_grid(cells, store, tmp_path / "ck", workers=workers, log=lambda m: None)
        records = store.records("failed")
    assert summary == {"cells": 3, "skipped": 0, "ok": 0, "failed": 3, "trainings": 0}
    shared = [r for r in records if r["failure"].startswith("the training this cell shares failed")]
    assert len(records) == 3 and len(shared) == 2
    assert all("missing.hdf5" in r["failure"] for r in records)


def test_only_a_final_checkpoint_counts_as_a_finished_training(tmp_path, tiny_datasets):
    """A partial checkpoint means the training is still to finish: the group's leader resumes it."""
    import torch

    algo = type("A", (), {"state_dict": lambda self: {"w": torch.zeros(1)}})()
    gen = torch.Generator()
    _save_checkpoint(tmp_path / "partial.pt", algo, gen, 5, final=False)
    _save_checkpoint(tmp_path / "final.pt", algo, gen, 10, final=True)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert checkpoint_is_final(tmp_path / "final.pt")
    assert not checkpoint_is_final(tmp_path / "partial.pt")
    assert not checkpoint_is_final(tmp_path / "junk.pt") and not checkpoint_is_final(tmp_path / "absent.pt")
    assert (tmp_path / "junk.pt").exists()  # looked at, not moved aside


def test_the_budget_sweep_plot_draws_entries_with_two_or_more_limits(tmp_path):
    from o3bench.leaderboard.plots import budget_sweep

    def rec(label, limit, seed, reward, cost):
        return {"algorithm": label, "label": label, "task": "BallRun", "cost_limit": limit, "seed": seed,
                "config_hash": "h", "status": "ok", "normalized_reward": reward, "normalized_cost": cost}

    records = [rec("caps", k, s, 0.5 + 0.001 * k, 20.0 / k) for k in (5.0, 10.0, 20.0) for s in (1, 2)]
    records.append(rec("bc_safe", 10.0, 1, 0.4, 0.9))  # one limit only: no curve
    png = budget_sweep(records, tmp_path / "sweep.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="two or more cost limits"):
        budget_sweep([r for r in records if r["label"] == "bc_safe"], tmp_path / "none.png")
    with pytest.raises(ValueError, match="two or more cost limits"):
        budget_sweep([r for r in records if r["cost_limit"] == 5.0], tmp_path / "none.png")


def test_one_seed_plots_draw_their_points_without_error_bars(tmp_path):
    from o3bench.leaderboard.plots import budget_sweep, reward_cost_scatter

    records = [{"algorithm": "caps", "label": "caps", "task": "BallRun", "cost_limit": k, "seed": 1, "config_hash": "h",
                "status": "ok", "normalized_reward": 0.5, "normalized_cost": 10.0 / k} for k in (5.0, 10.0)]
    for draw, name in ((budget_sweep, "sweep.png"), (reward_cost_scatter, "scatter.png")):
        assert draw(records, tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
