"""The TorchRL-backed TD3+BC oracle: same losses and steps as the native one, and O3SRL runs with it."""

from __future__ import annotations

import io
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")

from o3bench import algorithms  # noqa: E402
from o3bench.algorithms.base import make_config  # noqa: E402
from o3bench.algorithms.o3srl.oracles import ORACLES, TD3BCOracle  # noqa: E402
from o3bench.algorithms.core.sampling import Batch  # noqa: E402
from o3bench.algorithms.o3srl.torchrl_oracle import TorchRLTD3BCOracle  # noqa: E402
from conftest import synthetic_data, train_o3srl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OBS, ACT, HIDDEN, N = 5, 3, 64, 128  # act_dim > 1, so a sum-vs-mean over action dimensions would show
TOL = 1e-5


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """TorchRL vmaps the two Q nets (batched matmuls); with small nets on a busy machine intra-op threads
    only contend, so this file runs single-threaded (tens of seconds faster) and restores the setting."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


_data = synthetic_data


def _o3srl(overrides, cost_limit=5.0, steps=100, data=None, seed=0):
    return train_o3srl({"oracle": "torchrl_td3bc", "critic_mode": "single", **overrides}, cost_limit, steps, data, seed)


# ---------------------------------------------------------------- equivalence with the native oracle

def _pair(**options):
    kw = dict(obs_mean=torch.linspace(-1, 1, OBS), obs_std=torch.linspace(0.5, 2, OBS), hidden=HIDDEN,
              lr=3e-4, gamma=0.99, tau=0.005, policy_noise=0.0, **options)
    native = TD3BCOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(0), **kw)
    trl = TorchRLTD3BCOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(1), **kw)  # other init
    with torch.no_grad():
        # Targets different from the online nets, so that using the wrong copy would show.
        g = torch.Generator().manual_seed(2)
        for p in [*native.actor_target.parameters(), *native.critic_targets.parameters()]:
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    _copy_native_into(native, trl)
    return native, trl


def _q_key(name):  # "0.weight" of the native mlp -> the loss's nested key
    layer, kind = name.split(".")
    return ("module", "net", layer, kind)


@torch.no_grad()
def _copy_native_into(native, trl):
    loss = trl.loss
    trl.actor.load_state_dict(native.actor.state_dict())  # the same tensors as loss.actor_network_params
    for name, p in native.actor_target.named_parameters():
        loss.target_actor_network_params.get(("module", *name.split("."))).copy_(p)
    for online, target in ((native.critics, loss.qvalue_network_params),
                           (native.critic_targets, loss.target_qvalue_network_params)):
        for i in range(2):  # the "shaped" critic's twins are heads 0 and 1 of the ensemble
            for name, p in online.head_state(i).items():
                target.get(_q_key(name))[i].copy_(p)


def _flat(native, trl):
    """Every parameter of both oracles, keyed alike: actor, actor target, Q1/Q2 and their targets."""
    loss = trl.loss
    a, b = {}, {}
    for name, p in native.actor.named_parameters():
        a["actor." + name], b["actor." + name] = p, loss.actor_network_params.get(("module", *name.split(".")))
    for name, p in native.actor_target.named_parameters():
        a["actor_t." + name] = p
        b["actor_t." + name] = loss.target_actor_network_params.get(("module", *name.split(".")))
    for tag, online, stacked in (("q", native.critics, loss.qvalue_network_params),
                                 ("q_t", native.critic_targets, loss.target_qvalue_network_params)):
        for i in range(2):
            for name, p in online.head_state(i).items():
                a[f"{tag}{i + 1}.{name}"], b[f"{tag}{i + 1}.{name}"] = p, stacked.get(_q_key(name))[i]
    return a, b


def _assert_params_close(native, trl):
    a, b = _flat(native, trl)
    assert a.keys() == b.keys() and len(a) == 6 * 6
    for k in a:
        torch.testing.assert_close(b[k].detach(), a[k].detach(), atol=TOL, rtol=0, msg=lambda m: f"{k}: {m}")


def _batch(seed=3):
    g = torch.Generator().manual_seed(seed)
    terminals = (torch.rand(N, generator=g) < 0.2).float()  # some real ends: no bootstrap there
    return Batch(torch.randn(N, OBS, generator=g) * 2 + 1, torch.rand(N, ACT, generator=g) * 2 - 1,
                 torch.randn(N, generator=g), torch.rand(N, generator=g), torch.randn(N, OBS, generator=g) * 2 + 1,
                 terminals)


def test_same_losses_and_steps_as_the_native_oracle_with_copied_weights():
    """policy_noise = 0 on both (no random draw differs); policy_freq 2: steps 1 and 3 train the
    critic only, steps 2 and 4 also the actor and both targets. The critic and actor losses and every
    parameter (actor, both Q nets, their targets) agree to 1e-5 after each step; observed agreement
    on this CPU is ~5e-7 in the losses and ~6e-8 in the parameters."""
    native, trl = _pair()
    _assert_params_close(native, trl)
    batch = _batch()
    signals = {"shaped": batch.rewards - 0.7 * batch.costs}
    assert trl.value(batch.obs, "shaped") == pytest.approx(native.value(batch.obs, "shaped"), abs=TOL)
    start = {k: p.detach().clone() for k, p in _flat(native, trl)[0].items()}
    for step in (1, 2, 3, 4):
        out_n = native.update(batch, signals, {"shaped": 1.0})
        out_t = trl.update(batch, signals, {"shaped": 1.0})
        assert out_t.keys() == out_n.keys() == ({"critic_loss", "actor_loss"} if step % 2 == 0 else {"critic_loss"})
        for k in out_n:
            assert float(out_t[k]) == pytest.approx(float(out_n[k]), abs=TOL, rel=0), (step, k)
        _assert_params_close(native, trl)
    assert native.updates == trl.updates == 4
    assert trl.value(batch.obs, "shaped") == pytest.approx(native.value(batch.obs, "shaped"), abs=TOL)
    # Every group of weights moved by much more than the tolerance, so the agreement is not vacuous.
    now = {k: p.detach() for k, p in _flat(native, trl)[0].items()}
    for group in ("actor.", "actor_t.", "q1.", "q2.", "q_t1.", "q_t2."):
        moved = max(float((now[k] - start[k]).abs().max()) for k in now if k.startswith(group))
        assert moved > 10 * TOL, group


def test_same_generator_gives_the_native_initial_weights():
    native = TD3BCOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(4), hidden=HIDDEN)
    trl = TorchRLTD3BCOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(4), hidden=HIDDEN)
    for a, b in zip(*(d.values() for d in _flat(native, trl))):
        assert torch.equal(a, b)


def test_target_noise_follows_the_oracle_generator():
    """With the default noise, the update is reproducible from the generator and ignores the global RNG."""
    batch = _batch()
    signals = {"shaped": batch.rewards}
    losses = []
    for global_seed in (0, 1):
        torch.manual_seed(global_seed)
        trl = TorchRLTD3BCOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(0), hidden=HIDDEN)
        losses.append([float(trl.update(batch, signals, {"shaped": 1.0})["critic_loss"]) for _ in range(3)])
    assert losses[0] == losses[1]


# ---------------------------------------------------------------- inside O3SRL

@pytest.mark.parametrize("overrides", [{}, {"warm_start": False, "steps_per_round": 20},
                                       {"output_policy": "uniform_mixture", "mixture_snapshots": 3},
                                       {"lambda_learner": "fixed", "fixed_arm": 2}],
                         ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "defaults")
def test_o3srl_trains_and_logs_rounds(overrides):
    algo = _o3srl(overrides, steps=100)
    cfg = algo.config
    assert isinstance(algo.oracle, TorchRLTD3BCOracle) and algo.oracle.updates == 100
    assert len(algo.round_log) == 100 // cfg.steps_per_round
    for entry in algo.round_log:
        assert 0.0 <= entry["feedback"] <= 1.0
        assert abs(sum(entry["probabilities"]) - 1) < 1e-3
    algo.begin_episode(0)
    action = algo.act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    assert algo.report()["rounds"] == len(algo.round_log)


def test_checkpoint_round_trip_continues_identically():
    data = _data()
    a = _o3srl({}, steps=60, data=data)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    b = algorithms.get("o3srl")(a.config, a.ctx, a.seed)
    b.prepare(data)
    b.load_state_dict(state)
    gen_a, gen_b = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    for _ in range(5):  # crosses an actor/target step and a round end
        assert a.update(data.sample(64, gen_a)) == b.update(data.sample(64, gen_b))
    assert np.array_equal(a.bandit.probabilities(), b.bandit.probabilities())
    assert a.oracle.updates == b.oracle.updates == 65
    for (k, x), y in zip(a.oracle.loss.state_dict().items(), b.oracle.loss.state_dict().values()):
        assert torch.equal(x, y), k
    obs = np.ones(4, dtype=np.float32)
    assert np.array_equal(a.act(obs), b.act(obs))


@pytest.mark.parametrize("overrides", [{"critic_mode": "separate"}, {"arm_feedback": "split_critics"},
                                       {"arm_feedback": "cost_violation"}, {"lambda_learner": "ogd"}])
def test_unsupported_critic_sets_fail_naming_the_supported_switches(overrides):
    with pytest.raises(ValueError, match="critic_mode = 'single' with arm_feedback = 'lagrangian_critic'"):
        _o3srl(overrides, steps=1)


def test_registered_and_validated():
    assert "torchrl_td3bc" in ORACLES and ORACLES["torchrl_td3bc"].options == TD3BCOracle.options
    cfg = make_config(algorithms.get("o3srl").Config, {"oracle": "torchrl_td3bc", "critic_mode": "single"})
    assert cfg.oracle == "torchrl_td3bc"


def test_without_torchrl_o3bench_imports_and_the_oracle_names_the_extra():
    """In a fresh interpreter where torchrl and tensordict cannot be imported: o3bench imports, the
    config validates, and building the oracle fails naming the extra."""
    code = textwrap.dedent("""
        import sys
        sys.modules["torchrl"] = sys.modules["tensordict"] = None  # makes their import fail
        import numpy as np
        import algorithms, algorithms.o3srl
        from o3bench.algorithms.base import TaskContext, make_config
        from o3bench.algorithms.core.sampling import TransitionData
        z = np.zeros((10, 4), np.float32)
        data = TransitionData(z, z[:, :2], z[:, 0], z[:, 0], z, z[:, 0], z[:, 0] > 0)
        cls = algorithms.get("o3srl")
        algo = cls(make_config(cls.Config, {"oracle": "torchrl_td3bc", "critic_mode": "single"}),
                   TaskContext("S", 4, 2, 50, 5.0), 0)
        try:
            algo.prepare(data)
        except ImportError as err:
            print("ERROR:", err)
    """)
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "ERROR: oracle 'torchrl_td3bc' needs TorchRL: pip install 'o3bench[torchrl]'" in run.stdout
