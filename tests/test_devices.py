"""``--device cpu|cuda|auto``: CUDA is refused before anything runs where it cannot be used, auto
falls back to the CPU, and a CPU run is the run it always was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.bench import devices
from o3bench.bench.cell import Cell, run_cell
from o3bench.bench.cli import main


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(devices, "cuda_available", lambda: False)


@pytest.fixture
def fake_cuda(monkeypatch):
    """Pretend a CUDA device exists (nothing here moves a tensor: only the decision is checked)."""
    monkeypatch.setattr(devices, "cuda_available", lambda: True)


def test_cpu_is_always_cpu_and_auto_falls_back_to_it_without_cuda(no_cuda):
    assert devices.resolve_device("cpu", ["o3srl", "bc_all"]) == "cpu"
    assert devices.resolve_device("auto", ["bc_all"]) == "cpu"


def test_cuda_without_a_cuda_device_is_refused_with_the_reason(no_cuda):
    with pytest.raises(devices.DeviceUnavailable, match="no CUDA device is available"):
        devices.resolve_device("cuda", ["bc_all"])


def test_with_cuda_auto_takes_it_only_when_every_algorithm_runs_there(fake_cuda):
    assert devices.resolve_device("auto", ["bc_all", "bc_safe"]) == "cuda"
    assert devices.resolve_device("auto", ["bc_all", "o3srl"]) == "cpu"
    assert devices.resolve_device("cuda", ["bc_all"]) == "cuda"
    with pytest.raises(devices.DeviceUnavailable, match="o3srl run.s. on the CPU only"):
        devices.resolve_device("cuda", ["bc_all", "o3srl"])


def test_an_unknown_device_is_refused():
    with pytest.raises(devices.DeviceUnavailable, match="not one of cpu, cuda, auto"):
        devices.resolve_device("tpu", ["bc_all"])


def test_every_algorithm_declares_the_cpu():
    for name in algorithms.names():
        assert "cpu" in algorithms.get(name).devices, name


@pytest.mark.parametrize("argv", [["--device", "cuda"], ["--eval-batch", "0"]])
def test_the_cli_refuses_before_anything_runs(tmp_path, capsys, no_cuda, argv):
    store = tmp_path / "runs" / "s.sqlite"
    code = main(["run", "--store", str(store), "--algorithms", "bc_all", "--tasks", "BallRun", "--seeds", "1",
                 "--cost-limits", "10", "--steps", "5", "--episodes", "1"] + argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("o3bench: error:")
    assert ("CUDA" in err[0]) if "--device" in argv else ("--eval-batch" in err[0])
    assert not (tmp_path / "runs").exists()  # no store, no checkpoint, no dataset written


def test_moving_a_cpu_only_algorithm_elsewhere_is_refused():
    cls = algorithms.get("o3srl")
    algo = cls.__new__(cls)
    with pytest.raises(ValueError, match="o3srl runs on cpu only, not cuda"):
        algo.to("cuda")


def _comparable(record: dict) -> dict:
    out = {k: v for k, v in record.items() if k not in ("run", "provenance")}
    out["run"] = {k: v for k, v in record["run"].items() if k not in ("wall_seconds", "date", "train_seconds",
                                                                         "steps_per_s")}
    return out


def test_a_cpu_run_is_unchanged(tmp_path, tiny_datasets):
    """device='cpu' moves nothing: the record is the default run's, with no device field added."""
    cell = Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 30, "hidden": 32}, episodes=2,
                dataset=tiny_datasets["BallRun"])
    default = run_cell(cell, tmp_path / "a", log=lambda m: None)
    explicit = run_cell(cell, tmp_path / "b", log=lambda m: None, device="cpu")
    assert default["status"] == explicit["status"] == "ok"
    assert _comparable(explicit) == _comparable(default)
    assert "device" not in explicit["run"]


def test_bc_moved_to_the_cpu_acts_as_before():
    """``to`` is the path a CUDA run takes (networks and data statistics move); on the CPU it must be
    the identity, so the same code serves both devices."""
    from o3bench.algorithms.base import TaskContext, make_config
    from conftest import synthetic_data

    cls = algorithms.get("bc_all")
    algo = cls(make_config(cls.Config, {"hidden": 16, "state_norm": True}), TaskContext("T", 4, 2, 50, 5.0), 0)
    data = algo.prepare(synthetic_data())
    obs = data.obs[:5].numpy()
    before = algo.act_batch(obs, [None] * 5)
    assert algo.to("cpu") is algo and algo.device == torch.device("cpu")
    np.testing.assert_array_equal(algo.act_batch(obs, [None] * 5), before)
    assert data.to("cpu") is data
