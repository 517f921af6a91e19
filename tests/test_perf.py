"""`o3bench perf`: its reference loop does the arithmetic of the o3bench update it is set against
(else the ratio measures two different algorithms), and the report's ratios are quotients of the
rates of one run."""

from __future__ import annotations

import json

import pytest

import torch

from o3bench.algorithms.o3srl.oracles import TD3BCOracle
from o3bench.algorithms.core.sampling import Batch
from o3bench.bench import cli
from o3bench.bench.perf.suite import ReferenceTD3BC


def _batch(gen: torch.Generator, n: int = 64) -> Batch:
    obs = torch.randn(n, 8, generator=gen)
    return Batch(obs, torch.rand(n, 2, generator=gen) * 2 - 1, torch.randn(n, generator=gen),
                 (torch.rand(n, generator=gen) < 0.3).float(), torch.randn(n, 8, generator=gen),
                 (torch.rand(n, generator=gen) < 0.1).float(), torch.zeros(n))


def test_the_o3srl_reference_loop_is_o3srls_default_oracle_step():
    lam = 0.7
    ref = ReferenceTD3BC(8, 2, ("reward", "cost"), lam=lam, policy_noise=0.0)
    oracle = TD3BCOracle(8, 2, ["reward", "cost"], torch.Generator().manual_seed(1), time_limits="bootstrap",
                         target_twin={"cost": "mean"}, read_twin={"cost": "max"}, bc_critics=("reward",),
                         policy_noise=0.0)
    with torch.no_grad():
        oracle.actor.net.load_state_dict(ref.actor[0].state_dict())
        oracle.actor_target.load_state_dict(oracle.actor.state_dict())
        oracle.critics.load_from_mlps([*ref.q["reward"], *ref.q["cost"]])
        oracle.critic_targets.load_state_dict(oracle.critics.state_dict())
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        b = _batch(gen)
        threshold = 0.05
        signals = {"reward": b.rewards * 0.1, "cost": b.costs - threshold}
        ref_losses = ref.update(b, signals)
        ours = oracle.update(b, signals, {"reward": 1.0, "cost": -lam})
        assert abs(float(ours["critic_loss"]) - (ref_losses["reward_loss"] + ref_losses["cost_loss"])) < 1e-4
    for p_ref, p_ours in zip(ref.actor[0].parameters(), oracle.actor.net.parameters()):
        assert torch.allclose(p_ref, p_ours, atol=1e-5)
    q = oracle.critics(torch.zeros(3, 8), torch.zeros(3, 2)).view(2, 2, -1)
    x = torch.zeros(3, 10)
    assert torch.allclose(q[1, 1], ref.q["cost"][1](x).squeeze(-1), atol=1e-5)


def test_perf_reports_ratios_of_its_own_rates(tmp_path, capsys):
    out = tmp_path / "perf.json"
    assert cli.main(["perf", "--algorithms", "bc_all,o3srl", "--sections", "updates", "--blocks", "1",
                     "--block-seconds", "0.01", "--json", str(out)]) == 0
    result = json.loads(out.read_text())["updates"]
    rates, ratios = result["rates"], result["ratios"]
    assert set(rates) == {"bc_all", "o3srl", "reference_td3bc", "reference_o3srl_td3bc"}
    assert ratios["o3srl"]["against"] == "reference_o3srl_td3bc" and ratios["o3srl"]["same_update"]
    assert ratios["bc_all"]["against"] == "reference_td3bc" and not ratios["bc_all"]["same_update"]
    for name, r in ratios.items():
        ref = rates[r["against"]]
        assert abs(r["ratio"] - rates[name]["steps_per_cpu_s"] / ref["steps_per_cpu_s"]) < 1e-9
    assert "o3srl" in capsys.readouterr().out


def test_perf_refuses_bad_arguments(capsys):
    assert cli.main(["perf", "--algorithms", "o3sr"]) == 2
    assert "o3srl" in capsys.readouterr().err
    assert cli.main(["perf", "--shape", "8by2"]) == 2
    assert "OBSxACT" in capsys.readouterr().err
    assert cli.main(["perf", "--sections", "updates,gpu"]) == 2
    assert "gpu" in capsys.readouterr().err


def test_stacked_seeds_train_as_the_separate_learners_would(monkeypatch):
    """StackedTD3BC (bench.perf.peers, the stacked side of `o3bench perf --sections peers`) is n
    TD3+BC learners: from the same weights, on the same batches, each seed's slice follows the
    single-critic oracle's trajectory (target noise off on both sides, so the draws cannot differ)."""
    from o3bench.bench.perf import peers

    monkeypatch.setitem(peers.TD3BC, "policy_noise", 0.0)
    n = 3
    stacked = peers.StackedTD3BC(n, 8, 2, seed=5)
    singles = [TD3BCOracle(8, 2, ["reward"], torch.Generator().manual_seed(i), time_limits="terminal",
                           policy_noise=0.0) for i in range(n)]
    with torch.no_grad():
        for i, o in enumerate(singles):
            linears = [m for m in o.actor.net if isinstance(m, torch.nn.Linear)]
            for layer, lin in zip(stacked.actor.layers, linears):
                layer.weight[i].copy_(lin.weight.T)
                layer.bias[i, 0].copy_(lin.bias)
            for h in range(2):
                for layer, src in zip(stacked.critics.linear_layers(), o.critics.linear_layers()):
                    layer.weight[2 * i + h].copy_(src.weight[h])
                    layer.bias[2 * i + h].copy_(src.bias[h])
        stacked.actor_target.load_state_dict(stacked.actor.state_dict())
        stacked.critic_targets.load_state_dict(stacked.critics.state_dict())
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):  # two actor updates (policy delay 2) and their target updates
        batches = [_batch(gen) for _ in range(n)]
        out = stacked.update(batches)
        losses = [o.update(b, {"reward": b.rewards}, {"reward": 1.0}) for o, b in zip(singles, batches)]
        assert abs(float(out["critic_loss"]) - sum(float(x["critic_loss"]) for x in losses)) < 1e-4
    x = torch.randn(5, 8, generator=gen)
    for i, o in enumerate(singles):
        assert torch.allclose(stacked.actor(x.expand(n, -1, -1))[i], o.actor(x), atol=1e-5)
        assert torch.allclose(stacked.actor_target(x.expand(n, -1, -1))[i], o.actor_target(x), atol=1e-5)
    q = stacked._q(stacked.critics, x.expand(n, -1, -1), torch.zeros(n, 5, 2))
    for i, o in enumerate(singles):
        assert torch.allclose(q[i], o.critics(x, torch.zeros(5, 2)), atol=1e-5)


def test_perf_peers_section_reports_td3bc_and_stacked_ratios(tmp_path, monkeypatch):
    monkeypatch.delenv("D3RLPY_SITE", raising=False)
    out = tmp_path / "perf.json"
    assert cli.main(["perf", "--sections", "peers", "--blocks", "1", "--block-seconds", "0.01",
                     "--json", str(out)]) == 0
    peers = json.loads(out.read_text())["peers"]
    cpu = {n: r["steps_per_cpu_s"] for n, r in peers["rates"].items()}
    assert peers["ratios"]["td3bc / reference_td3bc"] == cpu["td3bc"] / cpu["reference_td3bc"]
    assert peers["ratios"]["stacked_td3bc_x3 / separate_td3bc_x3"] == cpu["stacked_td3bc_x3"] / cpu["separate_td3bc_x3"]
    if peers["d3rlpy"] is None:  # the venv has no d3rlpy: the section says so instead of a ratio
        assert "d3rlpy" in peers["d3rlpy_missing"] and "td3bc / d3rlpy_td3bc" not in peers["ratios"]


def test_perf_bf16_twins_report_their_gain_over_their_own_float32(tmp_path):
    out = tmp_path / "perf.json"
    assert cli.main(["perf", "--algorithms", "bc_all", "--sections", "updates", "--bf16", "--blocks", "1",
                     "--block-seconds", "0.01", "--json", str(out)]) == 0
    result = json.loads(out.read_text())["updates"]
    rates, ratio = result["rates"], result["ratios"]["bc_all@bf16"]
    assert "bc_all@bf16" in rates and ratio["against"] == "reference_td3bc"
    assert ratio["over_float32"] == rates["bc_all@bf16"]["steps_per_cpu_s"] / rates["bc_all"]["steps_per_cpu_s"]


def test_a_bf16_twin_runs_its_step_under_bf16_autocast():
    from o3bench.bench.perf.suite import Entry, bf16_entry

    def step(batch):
        return torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    plain = Entry("x", step, 8)
    assert plain.step(None) is False and bf16_entry(plain).step(None) is True and bf16_entry(plain).name == "x@bf16"


def test_perf_times_the_updates_on_a_device_with_wall_clock_ratios():
    """``--device``: every entry, the reference loops too, trains on the device (the stand-in here:
    an entry with a tensor left on the CPU fails there), the clock waits for the device's queue,
    and the ratios divide wall-clock rates (a device's work is not the process's CPU time)."""
    from o3bench.bench.perf.suite import measure_updates, render
    from o3bench.testing import standin_available, standin_device

    if standin_available() is not None:
        pytest.skip(standin_available())
    with standin_device() as device:
        result = measure_updates(["bc_all", "o3srl"], blocks=1, block_seconds=0.01, device=str(device))
    assert result["device"] == "lazy" and result["ratio_of"] == "steps_per_s"
    rates, ratio = result["rates"], result["ratios"]["o3srl"]
    assert ratio["against"] == "reference_o3srl_td3bc"
    assert ratio["ratio"] == rates["o3srl"]["steps_per_s"] / rates["reference_o3srl_td3bc"]["steps_per_s"]
    assert all(r["steps"] >= 1 for r in rates.values())
    assert "gradient steps on lazy" in render({"machine": "m", "torch_threads": 1, "updates": result})
    assert "ratio (wall-clock steps/s)" in render({"machine": "m", "torch_threads": 1, "updates": result})


def test_perf_on_cuda_without_one_is_refused(capsys, monkeypatch):
    from o3bench.bench import devices

    monkeypatch.setattr(devices, "cuda_available", lambda: False)
    assert cli.main(["perf", "--algorithms", "bc_all", "--sections", "updates", "--device", "cuda"]) == 2
    assert "no CUDA device is available" in capsys.readouterr().err


def test_the_device_check_passes_the_builtins_and_names_a_failure(tmp_path, capsys, monkeypatch):
    """``python -m o3bench.bench.perf.device_check``, the one command for a GPU machine, on the
    stand-in: a passing algorithm exits 0; one that leaves a tensor on the CPU exits 1 with its name
    and reason."""
    from o3bench.algorithms.bc import BCAll
    from o3bench.bench.perf import device_check
    from o3bench.testing import standin_available

    if standin_available() is not None:
        pytest.skip(standin_available())
    out = tmp_path / "check.json"
    assert device_check.main(["--device", "lazy", "--algorithms", "bc_all,bc_safe", "--no-perf", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["checks"] == {"bc_all": None, "bc_safe": None}
    assert "2 of 2 algorithms pass" in capsys.readouterr().out
    monkeypatch.setattr(BCAll, "move_tensors", lambda self, device: None)  # state statistics left behind
    assert device_check.main(["--device", "lazy", "--algorithms", "bc_all", "--no-perf"]) == 1
    text = capsys.readouterr().out
    assert "0 of 1 algorithms pass" in text and "FAIL bc_all: contract check 'device'" in text


def test_the_device_check_without_the_device_says_so(capsys, monkeypatch):
    from o3bench.bench.perf import device_check

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert device_check.main(["--device", "cuda", "--no-perf"]) == 2
    assert "no CUDA device is available" in capsys.readouterr().err


def _matmul_step(extra_exp: int = 0):
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(384, 384, generator=gen), torch.randn(384, 384, generator=gen)
    big = torch.randn(400_000, generator=gen)

    def step(_batch) -> None:
        for _ in range(3):
            torch.mm(a, b)
        for _ in range(extra_exp):
            torch.exp(big)
    return step


def test_the_kernel_profile_sums_the_products_per_step_on_known_times(monkeypatch):
    """On a profiler and a clock that report known times: two plain steps in 40 ms (20 ms a step);
    two profiled steps whose products (mm, addmm) took 8 ms of self time and 4e8 FLOP, so 4 ms a
    step, a share of 0.2, 50 GFLOP/s, a bound of 250 steps/s; the other operators largest first."""
    from types import SimpleNamespace

    import torch.profiler

    from o3bench.bench.perf import suite

    class KnownProfile:
        def __init__(self, activities=None, with_flops=False):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def key_averages(self):
            return [SimpleNamespace(key=k, self_cpu_time_total=us, flops=f) for k, us, f in (
                ("aten::relu", 1000.0, 0), ("aten::mm", 6000.0, 3e8), ("aten::exp", 4000.0, 0),
                ("aten::addmm", 2000.0, 1e8))]

    clock = iter([0.0, 0.040])
    monkeypatch.setattr(torch.profiler, "profile", KnownProfile)
    monkeypatch.setattr(suite, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    out = suite.kernel_profile(lambda batch: None, [None] * 4)
    assert out["steps"] == 2 and out["step_ms"] == pytest.approx(20.0) and out["matmul_ms"] == pytest.approx(4.0)
    assert out["matmul_share"] == pytest.approx(0.2) and out["matmul_gflops"] == pytest.approx(50.0)
    assert out["bound_steps_per_s"] == pytest.approx(250.0)
    assert out["top_other_ops"] == [("aten::exp", pytest.approx(2.0)), ("aten::relu", pytest.approx(0.5))]


def test_the_kernel_profile_counts_the_matrix_products_of_a_step():
    """On the real profiler: a step of matrix products alone spends most of its time in them, at a
    FLOP rate the profiler counted; the same step with much elementwise work beside it spends less,
    and names that work. The bounds are loose: the two halves are timed apart, and a machine busy
    with other work can stretch either (a two-worker test run read a share of 0.58)."""
    from o3bench.bench.perf.suite import kernel_profile

    torch.set_num_threads(1)
    kernel_profile(_matmul_step(), [None] * 4)  # a process's first products run slower: not measured
    alone = kernel_profile(_matmul_step(), [None] * 16)
    assert 0.25 < alone["matmul_share"] <= 4.0 and alone["matmul_gflops"] > 1.0
    mixed = kernel_profile(_matmul_step(extra_exp=100), [None] * 16)
    assert mixed["matmul_share"] < alone["matmul_share"]
    assert mixed["top_other_ops"][0][0] == "aten::exp"
    with pytest.raises(ValueError, match="two batches"):
        kernel_profile(_matmul_step(), [None])


def test_perf_kernels_section_profiles_each_update(tmp_path, capsys):
    out = tmp_path / "perf.json"
    assert cli.main(["perf", "--algorithms", "bc_all", "--sections", "kernels", "--block-seconds", "0.02",
                     "--json", str(out)]) == 0
    row = json.loads(out.read_text())["kernels"]["algorithms"]["bc_all"]
    assert row["batch_size"] == 512 and row["steps"] >= 2
    assert 0.0 < row["matmul_share"] <= 4.0  # two wall-clock timings taken apart: loose on a busy machine
    assert "bc_all" in capsys.readouterr().out
