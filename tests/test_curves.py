"""Learning curves in the record: the points land at the interval, as window means of what
``update`` returned; a resumed training's curve is the uninterrupted one's; records and
checkpoints written before curves existed still load."""

from __future__ import annotations

import pytest
import torch

from o3bench.bench.cell import Cell, _save_checkpoint, read_checkpoint, run_cell
from o3bench.bench.curves import DEFAULT_POINTS, CurveRecorder, resolve_every


def _cell(datasets, steps=300, **kw):
    return Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": steps, "hidden": 32}, episodes=1,
                dataset=datasets["BallRun"], checkpoint_every=100, **kw)


def test_recorder_keeps_the_mean_of_each_window_and_marks_absent_metrics():
    rec = CurveRecorder(3)
    for step in range(1, 10):
        metrics = {"loss": float(step), "t": torch.tensor(2.0 * step)}
        if step >= 5:
            metrics["late"] = 1.0  # a metric that appears mid-training (e.g. after a warm-up)
        rec.add(step, metrics)
    c = rec.curves()
    assert c["every"] == 3 and c["step"] == [3, 6, 9]
    assert c["metrics"]["loss"] == [2.0, 5.0, 8.0]  # means of 1..3, 4..6, 7..9
    assert c["metrics"]["t"] == [4.0, 10.0, 16.0]
    assert c["metrics"]["late"] == [None, 1.0, 1.0]


def test_the_default_interval_gives_about_a_hundred_points():
    assert resolve_every(0, 100_000) == 100_000 // DEFAULT_POINTS
    assert resolve_every(0, 2000) == 20 and resolve_every(0, 30) == 1
    assert resolve_every(250, 2000) == 250
    with pytest.raises(ValueError, match="metrics_every must be >= 0"):
        resolve_every(-1, 100)


def test_curve_points_land_in_the_record_at_the_interval(tmp_path, tiny_datasets):
    rec = run_cell(_cell(tiny_datasets, steps=120, metrics_every=40), tmp_path, log=lambda m: None)
    assert rec["status"] == "ok", rec.get("failure")
    curves = rec["curves"]
    assert curves["every"] == 40 and curves["step"] == [40, 80, 120]
    assert set(curves["metrics"]) == {"bc_loss"}
    losses = curves["metrics"]["bc_loss"]
    assert len(losses) == 3 and all(isinstance(x, float) and x > 0 for x in losses)
    assert losses[-1] < losses[0]  # BC's loss falls as it fits the data
    auto = run_cell(_cell(tiny_datasets, steps=200), tmp_path / "auto", log=lambda m: None)
    assert auto["curves"]["every"] == 2 and len(auto["curves"]["step"]) == DEFAULT_POINTS


def test_a_resumed_training_keeps_its_curve_and_equals_the_uninterrupted_one(tmp_path, tiny_datasets):
    full = run_cell(_cell(tiny_datasets, metrics_every=30), tmp_path / "full", log=lambda m: None)
    cell = _cell(tiny_datasets, metrics_every=30)
    import o3bench.algorithms.bc as bc

    original = bc.BCAll.update

    def dying(self, batch):  # dies at step 251, after the checkpoint at 200 and mid-window (241..270)
        if self.steps_done == 250:
            raise KeyboardInterrupt
        return original(self, batch)

    bc.BCAll.update = dying
    try:
        with pytest.raises(KeyboardInterrupt):
            run_cell(cell, tmp_path / "resumed", log=lambda m: None)
    finally:
        bc.BCAll.update = original
    saved = read_checkpoint(tmp_path / "resumed" / cell.checkpoint_name())
    assert saved["step"] == 200 and saved["curves"]["step"] == [30, 60, 90, 120, 150, 180]
    assert saved["curves"]["counts"] == {"bc_loss": 20}  # the open window 181..200 travels too
    resumed = run_cell(cell, tmp_path / "resumed", log=lambda m: None)
    assert resumed["checkpoint"]["resumed_from"] == 200
    assert resumed["curves"]["step"] == list(range(30, 301, 30))
    assert resumed["curves"] == full["curves"]


def test_a_cell_that_only_evaluates_carries_the_trainings_curve(tmp_path, tiny_datasets):
    first = run_cell(_cell(tiny_datasets, steps=100, metrics_every=25), tmp_path, log=lambda m: None)
    again = run_cell(_cell(tiny_datasets, steps=100, metrics_every=25), tmp_path, log=lambda m: None,
                     evaluate_only=True)
    assert again["checkpoint"]["resumed_from"] == 100 and again["curves"] == first["curves"]


def test_a_checkpoint_of_format_3_without_a_curve_still_resumes(tmp_path, tiny_datasets):
    cell = _cell(tiny_datasets, steps=100, metrics_every=25)
    full = run_cell(cell, tmp_path / "full", log=lambda m: None)
    ck = tmp_path / "old" / cell.checkpoint_name()
    ck.parent.mkdir()
    state = read_checkpoint(tmp_path / "full" / cell.checkpoint_name())
    import o3bench.bench.cell as bench_cell

    class Algo:  # what a format-3 writer saved: the same training, no curve
        def state_dict(self):
            return state["algorithm"]

    gen = torch.Generator()
    gen.set_state(state["sampler"])
    old_format = bench_cell.CHECKPOINT_FORMAT
    bench_cell.CHECKPOINT_FORMAT = 3
    try:
        _save_checkpoint(ck, Algo(), gen, 100, final=True)
    finally:
        bench_cell.CHECKPOINT_FORMAT = old_format
    assert read_checkpoint(ck)["format"] == 3 and read_checkpoint(ck)["curves"] is None
    rec = run_cell(cell, ck.parent, log=lambda m: None)
    assert rec["status"] == "ok" and rec["evaluation"]["returns"] == full["evaluation"]["returns"]
    assert rec["curves"]["step"] == []  # the points before the old checkpoint are unknown, none invented


def test_a_suites_metrics_every_reaches_its_cells(tmp_path):
    from o3bench.bench.cli import build_cells, parser

    suite = tmp_path / "s.toml"
    suite.write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\ncost_limits = [10]\nseeds = [1]\n'
                     'metrics_every = 7\n')
    cells = build_cells(parser().parse_args(["run", "--suite", str(suite)]))
    assert [c.metrics_every for c in cells] == [7]
    suite.write_text(suite.read_text().replace("metrics_every = 7\n", ""))
    assert [c.metrics_every for c in build_cells(parser().parse_args(["run", "--suite", str(suite)]))] == [0]
