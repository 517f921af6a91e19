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


@pytest.fixture
def o3srl_cpu_only(monkeypatch):
    """o3srl as a plugin that runs on the CPU only would declare itself."""
    monkeypatch.setattr(algorithms.get("o3srl"), "devices", ("cpu",))


def test_every_builtin_declares_cuda():
    """Each one passes the contract check ``device`` (tests/test_contract.py), which trains it on
    a device other than the CPU."""
    for name in algorithms.builtin_names():
        assert "cuda" in algorithms.get(name).devices, name


def test_with_cuda_auto_takes_it_only_when_every_algorithm_runs_there(fake_cuda, o3srl_cpu_only):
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


def test_moving_a_cpu_only_algorithm_elsewhere_is_refused(o3srl_cpu_only):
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


def test_a_cell_trained_on_a_device_evaluates_from_its_checkpoint_on_the_cpu(tmp_path, tiny_datasets):
    """The harness's device path end to end, on the stand-in device: the networks and data move,
    the training checkpoints and resumes there, the record is the CPU run's (same draws, float
    rounding apart) and names the device, and the checkpoint it wrote (CPU tensors) evaluates on
    the CPU to the same numbers (the device's float rounding apart)."""
    from o3bench.testing import standin_available, standin_device

    if standin_available() is not None:
        pytest.skip(standin_available())
    cell = Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 30, "hidden": 32}, episodes=2,
                dataset=tiny_datasets["BallRun"], checkpoint_every=10)
    cpu = run_cell(cell, tmp_path / "cpu", log=lambda m: None)
    with standin_device() as device:
        on_device = run_cell(cell, tmp_path / "dev", log=lambda m: None, device=str(device))
    assert cpu["status"] == on_device["status"] == "ok", on_device.get("failure")
    assert on_device["run"]["device"] == "lazy" and "device" not in cpu["run"]
    for key in ("normalized_reward", "normalized_cost", "mean_return"):
        assert on_device[key] == pytest.approx(cpu[key], rel=1e-4, abs=1e-6), key
    assert on_device["curves"]["metrics"]["bc_loss"] == pytest.approx(cpu["curves"]["metrics"]["bc_loss"], rel=1e-4)
    state = torch.load(tmp_path / "dev" / cell.checkpoint_name(), weights_only=True)
    assert all(t.device.type == "cpu" for t in _tensors(state))
    again = run_cell(cell, tmp_path / "dev", log=lambda m: None, evaluate_only=True)  # on the CPU
    assert again["status"] == "ok" and again["training"]["trained"] is False
    assert again["evaluation"]["returns"] == pytest.approx(on_device["evaluation"]["returns"], rel=1e-6)


def test_a_cell_resumes_on_a_device_from_a_cpu_checkpoint(tmp_path, tiny_datasets, monkeypatch):
    """A training killed on the CPU after its step-20 checkpoint and resumed on the device ends
    where the CPU alone ends (optimiser states load onto the moved networks), and one killed on
    the device resumes on the CPU from its step-20 checkpoint (on a device, the metrics of the
    steps before a checkpoint are read before it is written)."""
    from o3bench.algorithms.bc import BCAll
    from o3bench.testing import standin_available, standin_device

    if standin_available() is not None:
        pytest.skip(standin_available())
    cell = Cell("bc_all", "BallRun", 10.0, 1, {"hidden": 32, "total_steps": 30}, episodes=1,
                dataset=tiny_datasets["BallRun"], checkpoint_every=10)
    whole = run_cell(cell, tmp_path / "cpu", log=lambda m: None)
    original = BCAll.update

    def dying(self, batch):
        if self.steps_done == 25:
            raise KeyboardInterrupt
        return original(self, batch)

    monkeypatch.setattr(BCAll, "update", dying)
    with pytest.raises(KeyboardInterrupt):
        run_cell(cell, tmp_path / "mixed", log=lambda m: None)
    monkeypatch.setattr(BCAll, "update", original)
    with standin_device() as device:
        resumed = run_cell(cell, tmp_path / "mixed", log=lambda m: None, device=str(device))
    assert resumed["status"] == "ok", resumed.get("failure")
    assert resumed["checkpoint"]["resumed_from"] == 20 and resumed["run"]["device"] == "lazy"
    assert resumed["curves"]["metrics"]["bc_loss"] == pytest.approx(whole["curves"]["metrics"]["bc_loss"], rel=1e-4)
    assert resumed["normalized_reward"] == pytest.approx(whole["normalized_reward"], rel=1e-4, abs=1e-6)
    # and the other way: killed on the device after its step-20 checkpoint, resumed on the CPU
    monkeypatch.setattr(BCAll, "update", dying)
    with standin_device() as device, pytest.raises(KeyboardInterrupt):
        run_cell(cell, tmp_path / "back", log=lambda m: None, device=str(device))
    monkeypatch.setattr(BCAll, "update", original)
    back = run_cell(cell, tmp_path / "back", log=lambda m: None)
    assert back["checkpoint"]["resumed_from"] == 20 and "device" not in back["run"]
    assert back["curves"]["metrics"]["bc_loss"] == pytest.approx(whole["curves"]["metrics"]["bc_loss"], rel=1e-4)


def test_an_oracle_bound_to_the_cpu_is_refused_on_a_device():
    """O3SRL with a TorchRL oracle declares cuda as O3SRL does, but that oracle cannot leave the
    CPU: moving it fails with the reason and the native oracle to use instead."""
    pytest.importorskip("torchrl")
    from o3bench.algorithms.base import TaskContext, make_config
    from o3bench.testing import standin_available, standin_device, synthetic_data as contract_data

    if standin_available() is not None:
        pytest.skip(standin_available())
    cls = algorithms.get("o3srl")
    cfg = make_config(cls.Config, {"oracle": "torchrl_td3bc", "critic_mode": "single", "arm_feedback": "lagrangian_critic",
                                   "hidden": 16, "total_steps": 4})
    algo = cls(cfg, TaskContext("T", 6, 2, 50, 5.0), 0)
    algo.prepare(contract_data())
    with standin_device() as device, pytest.raises(ValueError, match="runs on the CPU only.*oracle = 'td3bc'"):
        algo.to(device)


# ---------------------------------------------------------------- precision
def test_a_bf16_cell_is_a_cell_of_its_own_and_float32_keeps_its_key():
    f32 = Cell("o3srl", "BallRun", 10.0, 1, {"total_steps": 30})
    bf16 = Cell("o3srl", "BallRun", 10.0, 1, {"total_steps": 30}, precision="bf16")
    assert "precision" not in f32.setup() and bf16.setup()["precision"] == "bf16"
    assert f32.key != bf16.key and f32.checkpoint_name() != bf16.checkpoint_name()
    assert (f32.name, bf16.name) == ("o3srl", "o3srl@bf16")


def test_bf16_trains_in_bfloat16_and_keeps_float32_weights(tmp_path, tiny_datasets):
    """The gradient steps run under bf16 autocast (their losses are not float32's), the training
    learns as the float32 one does (the last window's loss close to float32's: autocast's copies of
    the weights are renewed every step), the trained weights stay float32, and the record's setup
    names the precision."""
    cells = {p: Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 300, "hidden": 32}, episodes=2,
                     dataset=tiny_datasets["BallRun"], precision=p) for p in ("float32", "bf16")}
    records = {p: run_cell(c, tmp_path / p, log=lambda m: None) for p, c in cells.items()}
    assert all(r["status"] == "ok" for r in records.values())
    assert records["bf16"]["setup"]["precision"] == "bf16" and records["bf16"]["label"] == "bc_all@bf16"
    losses = {p: r["curves"]["metrics"]["bc_loss"] for p, r in records.items()}
    assert losses["float32"] != losses["bf16"]
    assert losses["float32"][-1] < 0.8 * losses["float32"][0]  # the float32 training learns ...
    assert losses["bf16"][-1] == pytest.approx(losses["float32"][-1], rel=0.05)  # ... and so does bf16
    state = torch.load(tmp_path / "bf16" / cells["bf16"].checkpoint_name(), weights_only=True)
    tensors = [t for t in _tensors(state) if t.is_floating_point()]
    assert tensors and all(t.dtype in (torch.float32, torch.float64) for t in tensors)  # none bfloat16


def _tensors(obj):
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _tensors(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _tensors(v)


def test_an_unknown_precision_is_refused(tmp_path, capsys):
    store = tmp_path / "runs" / "s.sqlite"
    with pytest.raises(SystemExit):
        main(["run", "--store", str(store), "--algorithms", "bc_all", "--precision", "fp8"])
    assert "fp8" in capsys.readouterr().err
    with pytest.raises(ValueError, match="precision 'fp16' is not one of float32, bf16"):
        devices.training_precision("fp16")
    assert not (tmp_path / "runs").exists()


def test_the_precision_diagnostic_pairs_float32_and_bf16_seeds():
    from o3bench.bench.diagnostics.precision import compare, render

    def rec(precision, seed, reward, cost):
        setup = {} if precision == "float32" else {"precision": precision}
        return {"status": "ok", "algorithm": "o3srl", "task": "BallRun", "cost_limit": 10.0, "seed": seed,
                "setup": setup, "normalized_reward": reward, "normalized_cost": cost}

    records = [rec("float32", 1, 0.2, 0.5), rec("float32", 2, 0.4, 0.7), rec("float32", 3, 0.3, 0.6),
               rec("bf16", 1, 0.35, 0.6), rec("bf16", 2, 0.25, 0.8), rec("bf16", 3, 0.45, 0.7)]
    (row,) = compare(records)
    assert row["seeds"] == (3, 3)
    assert row["normalized_reward"]["delta"] == pytest.approx(0.05)
    assert row["normalized_reward"]["in_std"] == pytest.approx(0.5)  # float32 std 0.1
    assert row["normalized_cost"]["in_std"] == pytest.approx(1.0) and row["within"]
    far = records[:3] + [rec("bf16", s, 0.3, 0.9) for s in (1, 2, 3)]  # cost 3 float32 stds away
    assert not compare(far)[0]["within"]
    assert "1 of 1" in render([row]) and compare(records[:3]) == []
    # seeds that agree to thousandths: a difference below the printed 0.01 is no difference
    tight = [rec("float32", s, 0.010 + s * 1e-4, 0.5) for s in (1, 2, 3)] + [rec("bf16", s, 0.015, 0.5) for s in (1, 2, 3)]
    assert compare(tight)[0]["within"]


def test_bf16_on_a_cpu_without_bf16_units_is_run_with_a_warning(tmp_path, capsys, monkeypatch, tiny_datasets):
    monkeypatch.setattr(devices, "cpu_has_bf16", lambda: False)
    store = tmp_path / "s.sqlite"
    args = ["run", "--store", str(store), "--algorithms", "bc_all", "--tasks", "BallRun", "--seeds", "1",
            "--steps", "3", "--episodes", "1", "--dataset", tiny_datasets["BallRun"], "--workers", "1"]
    assert main(args + ["--precision", "bf16"]) == 0
    assert "without AMX or AVX512-BF16" in capsys.readouterr().err
    monkeypatch.setattr(devices, "cpu_has_bf16", lambda: True)
    assert main(args + ["--precision", "bf16", "--store", str(tmp_path / "t.sqlite")]) == 0
    assert "AVX512-BF16" not in capsys.readouterr().err


def test_eval_tells_a_float32_cell_from_its_bf16_twin(tmp_path, capsys, tiny_datasets):
    from o3bench.bench.replay import load_trained
    from o3bench.bench.store import Store

    store = tmp_path / "s.sqlite"
    args = ["run", "--store", str(store), "--algorithms", "bc_all", "--tasks", "BallRun", "--seeds", "1",
            "--steps", "3", "--episodes", "1", "--dataset", tiny_datasets["BallRun"], "--workers", "1"]
    assert main(args) == 0 and main(args + ["--precision", "bf16"]) == 0
    with Store(store, readonly=True) as s:
        records = {r["label"]: r for r in s.records()}
    assert set(records) == {"bc_all", "bc_all@bf16"}
    algo, cell = load_trained(records["bc_all@bf16"], tmp_path / "checkpoints")
    assert cell.precision == "bf16" and cell.checkpoint_name() == records["bc_all@bf16"]["checkpoint"]["file"]
    capsys.readouterr()
    for name in ("bc_all", "bc_all@bf16"):  # each name picks its own cell, not "2 cells match"
        assert main(["eval", "--store", str(store), "--task", "BallRun", "--algorithm", name]) == 0


def test_a_suites_eval_batch_reaches_the_run_and_the_cli_overrides_it(tmp_path, tiny_datasets):
    from o3bench.bench.store import Store

    suite = tmp_path / "s.toml"
    suite.write_text('tasks = ["BallRun"]\nalgorithms = ["bc_all"]\ncost_limits = [10]\nseeds = [1]\n'
                     'episodes = 2\neval_batch = 2\n[algorithm_config.bc_all]\ntotal_steps = 3\n')
    common = ["run", "--suite", str(suite), "--dataset", tiny_datasets["BallRun"], "--workers", "1"]
    assert main(common + ["--store", str(tmp_path / "a.sqlite")]) == 0
    assert main(common + ["--store", str(tmp_path / "b.sqlite"), "--eval-batch", "1"]) == 0
    records = {}
    for name in "ab":
        with Store(tmp_path / f"{name}.sqlite", readonly=True) as s:
            (records[name],) = s.records()
    assert records["a"]["evaluation"]["batch_size"] == 2 and "batch_size" not in records["b"]["evaluation"]


@pytest.mark.parametrize("on_device", [False, True])
def test_a_nan_fails_the_cell_naming_its_step_on_either_device(tmp_path, tiny_datasets, monkeypatch, on_device):
    """The failure names the gradient step whose loss went non-finite. On a device the metrics are
    read a hundred steps at a time (no wait for the device every step), and the step named is the
    same; no checkpoint is written past it."""
    from o3bench.algorithms.bc import BCAll
    from o3bench.testing import standin_available, standin_device

    if on_device and standin_available() is not None:
        pytest.skip(standin_available())
    original = BCAll.update

    def poisoned(self, batch):
        out = original(self, batch)
        if self.steps_done == 37:
            return self.check_finite(bc_loss=torch.tensor(float("nan"), device=batch.obs.device))
        return out

    monkeypatch.setattr(BCAll, "update", poisoned)
    cell = Cell("bc_all", "BallRun", 10.0, 1, {"total_steps": 150, "hidden": 16}, episodes=1,
                dataset=tiny_datasets["BallRun"], checkpoint_every=50)
    if on_device:
        with standin_device() as device:
            record = run_cell(cell, tmp_path, log=lambda m: None, device=str(device))
    else:
        record = run_cell(cell, tmp_path, log=lambda m: None)
    assert record["status"] == "failed"
    assert record["failure"] == "non-finite loss at step 37: bc_loss became nan"
    assert not (tmp_path / cell.checkpoint_name()).exists()  # the first checkpoint (step 50) was never reached


def test_metrics_read_in_batches_equal_the_metrics_read_every_step():
    from o3bench.bench.cell import read_metrics

    steps = [(1, {"a": torch.tensor(0.5), "b": 2.0}), (2, {"a": torch.tensor(0.25), "b": 3.0})]
    assert read_metrics(steps) == [(1, {"a": 0.5, "b": 2.0}), (2, {"a": 0.25, "b": 3.0})]
    with pytest.raises(Exception, match="b became inf") as caught:
        read_metrics(steps + [(3, {"a": torch.tensor(1.0), "b": float("inf")})])
    assert caught.value.step == 3
