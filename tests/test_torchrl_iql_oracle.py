"""The TorchRL-backed IQL oracle: same losses and steps as the native gaussian IQL, and O3SRL runs with it.
Also: the native IQL's new ``iql_actor`` option leaves the deterministic default unchanged."""

from __future__ import annotations

import importlib.util
import io
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import make_config
from o3bench.algorithms.o3srl.oracles import ORACLES, GaussianActor, IQLOracle
from o3bench.algorithms.core.sampling import Batch
from conftest import synthetic_data, train_o3srl

ROOT = Path(__file__).resolve().parents[1]
OBS, ACT, HIDDEN, N = 5, 3, 64, 128  # act_dim > 1, so a sum-vs-mean over action dimensions would show
TOL = 1e-5
needs_torchrl = pytest.mark.skipif(importlib.util.find_spec("torchrl") is None, reason="torchrl is not installed")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small nets on a busy machine: intra-op threads only contend (see tests/test_torchrl_oracle.py)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _batch(seed=3, n=N, obs=OBS, act=ACT):
    g = torch.Generator().manual_seed(seed)
    terminals = (torch.rand(n, generator=g) < 0.2).float()  # some real ends: no bootstrap there
    return Batch(torch.randn(n, obs, generator=g) * 2 + 1, torch.rand(n, act, generator=g) * 2 - 1,
                 torch.randn(n, generator=g), torch.rand(n, generator=g), torch.randn(n, obs, generator=g) * 2 + 1,
                 terminals)


# ---------------------------------------------------------------- the native deterministic default

# IQLOracle(5, 3, ["reward", "cost"], seed 0, hidden 32), five updates on _batch(n=64)-like data, recorded
# on this code before the iql_actor option was added: (critic_loss, value_loss, actor_loss) per step.
BEFORE = [(3.0239052772521973, 0.023409295827150345, 0.6662634611129761),
          (2.9958767890930176, 0.02248169668018818, 0.6691685914993286),
          (2.9683494567871094, 0.021572506055235863, 0.6721605658531189),
          (2.9413657188415527, 0.020681381225585938, 0.6752418875694275),
          (2.9149556159973145, 0.019808445125818253, 0.6783618927001953)]
BEFORE_VALUE, BEFORE_PARAM_SUM = -0.011914306320250034, -4.653527735359603
BEFORE_ACT = [[-0.014531929977238178, 0.012919846922159195, -0.15170907974243164],
              [0.05539979785680771, 0.06307647377252579, -0.18423812091350555]]


def _baseline_batch():
    g = torch.Generator().manual_seed(3)
    n = 64
    return Batch(torch.randn(n, OBS, generator=g), torch.rand(n, ACT, generator=g) * 2 - 1, torch.randn(n, generator=g),
                 torch.rand(n, generator=g), torch.randn(n, OBS, generator=g), (torch.rand(n, generator=g) < .2).float())


@pytest.mark.parametrize("options", [{}, {"iql_actor": "deterministic"}], ids=["default", "explicit"])
def test_native_deterministic_iql_is_unchanged(options):
    """Two critics with a mixed actor weight: the numbers recorded before the option existed (same machine
    and torch; a tolerance of 1e-6 relative only absorbs a different BLAS)."""
    b = _baseline_batch()
    o = IQLOracle(OBS, ACT, ["reward", "cost"], torch.Generator().manual_seed(0), hidden=32, **options)
    assert o.iql_actor == "deterministic" and not isinstance(o.actor, GaussianActor)
    for want in BEFORE:
        out = o.update(b, {"reward": b.rewards, "cost": b.costs}, {"reward": 1.0, "cost": -0.5})
        got = tuple(float(out[k]) for k in ("critic_loss", "value_loss", "actor_loss"))
        assert got == pytest.approx(want, rel=1e-6, abs=1e-9)
    o.iql_feedback = "state_value"  # V(s), the value read before iql_feedback = "policy_q" became the default
    assert o.value(b.obs, "reward") == pytest.approx(BEFORE_VALUE, rel=1e-5)
    o.iql_feedback = "policy_q"
    with torch.no_grad():
        total = sum(float(p.double().sum()) for m in (o.actor, o.critics, o.values, o.critic_targets)
                    for p in m.parameters())
    assert total == pytest.approx(BEFORE_PARAM_SUM, rel=1e-6)
    np.testing.assert_allclose(o.act(b.obs[:2]).numpy(), BEFORE_ACT, atol=1e-6, rtol=0)


def test_native_gaussian_actor_loss_is_weighted_log_likelihood():
    """The gaussian actor's loss, recomputed by hand from the paper's formula, and its deterministic action
    is the tanh-bounded mean; the same generator gives the deterministic actor's MLP weights."""
    b = _baseline_batch()
    det = IQLOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(5), hidden=32)
    o = IQLOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(5), hidden=32, iql_actor="gaussian")
    assert isinstance(o.actor, GaussianActor)
    for a, c in zip(det.actor.net.parameters(), o.actor.net.parameters()):
        assert torch.equal(a, c)
    assert torch.equal(o.actor.log_std, torch.zeros(ACT))
    obs = o.normalise(b.obs)
    with torch.no_grad():
        o.actor.log_std.copy_(torch.tensor([-0.5, 0.1, 0.3]))
        adv = torch.minimum(*o.twins(obs, b.actions, target=True)["shaped"]) - o.values["shaped"](obs).squeeze(-1)
        w = torch.exp(3.0 * adv).clamp(max=100.0)
        mean = torch.tanh(o.actor.net(obs))
        std = o.actor.log_std.exp()
        logp = (-0.5 * ((b.actions - mean) / std) ** 2 - torch.log(std) - 0.5 * np.log(2 * np.pi)).sum(-1)
        want = float(-(w * logp).mean())
    got = float(o.update(b, {"shaped": b.rewards}, {"shaped": 1.0})["actor_loss"])
    assert got == pytest.approx(want, rel=1e-5)
    assert torch.equal(o.act(b.obs), torch.tanh(o.actor.net(o.normalise(b.obs))).detach())
    assert o.actor.log_std.grad is not None  # the log-std is trained


def test_iql_actor_validated():
    with pytest.raises(ValueError, match="iql_actor = 'stochastic' is not one of deterministic, gaussian"):
        IQLOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(0), hidden=8, iql_actor="stochastic")
    with pytest.raises(ValueError, match="iql_actor = 'stochastic' is not one of deterministic, gaussian"):
        make_config(algorithms.get("o3srl").Config, {"iql_actor": "stochastic"})
    assert make_config(algorithms.get("o3srl").Config, {}).iql_actor == "deterministic"


def test_native_gaussian_iql_inside_o3srl():
    algo = train_o3srl({"oracle": "iql", "iql_actor": "gaussian"}, 5.0, 60)
    assert isinstance(algo.oracle.actor, GaussianActor) and algo.oracle.updates == 60
    algo.begin_episode(0)
    action = algo.act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)


# ---------------------------------------------------------------- equivalence with the native oracle

def _trl():
    from o3bench.algorithms.o3srl.torchrl_iql_oracle import TorchRLIQLOracle
    return TorchRLIQLOracle


def _pair(**options):
    kw = dict(obs_mean=torch.linspace(-1, 1, OBS), obs_std=torch.linspace(0.5, 2, OBS), hidden=HIDDEN,
              lr=3e-4, gamma=0.99, tau=0.005, iql_actor="gaussian", **options)
    native = IQLOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(0), **kw)
    trl = _trl()(OBS, ACT, ["shaped"], torch.Generator().manual_seed(1), **kw)  # other init
    with torch.no_grad():
        # Targets different from the online nets and a non-zero, per-dimension log-std, so that using the
        # wrong copy or a wrong scale would show.
        g = torch.Generator().manual_seed(2)
        for p in native.critic_targets.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
        native.actor.log_std.copy_(torch.tensor([-0.7, 0.2, -0.1]))
        native.values["shaped"][-1].bias.sub_(0.6)  # advantages of both signs (at init V sits above Q)
    _copy_native_into(native, trl)
    return native, trl


def _q_key(name):  # "0.weight" of the native mlp -> the loss's nested key
    layer, kind = name.split(".")
    return ("module", "net", layer, kind)


def _actor_key(name):  # "net.0.weight" / "log_std" -> the loss's nested key
    return ("module", "0", "module", "actor", *name.split("."))


@torch.no_grad()
def _copy_native_into(native, trl):
    loss = trl.loss
    trl.actor.load_state_dict(native.actor.state_dict())  # the same tensors as loss.actor_network_params
    trl.value_net.load_state_dict(native.values["shaped"].state_dict())  # and loss.value_network_params
    for online, target in ((native.critics, loss.qvalue_network_params),
                           (native.critic_targets, loss.target_qvalue_network_params)):
        for i in range(2):  # the "shaped" critic's twins are heads 0 and 1 of the ensemble
            for name, p in online.head_state(i).items():
                target.get(_q_key(name))[i].copy_(p)


def _flat(native, trl):
    """Every parameter of both oracles, keyed alike: actor (MLP and log-std), V, Q1/Q2 and their targets,
    read on the TorchRL side from the loss module itself."""
    loss = trl.loss
    a, b = {}, {}
    for name, p in native.actor.named_parameters():
        a["actor." + name], b["actor." + name] = p, loss.actor_network_params.get(_actor_key(name))
    for name, p in native.values["shaped"].named_parameters():
        a["v." + name], b["v." + name] = p, loss.value_network_params.get(("module", *name.split(".")))
    for tag, online, stacked in (("q", native.critics, loss.qvalue_network_params),
                                 ("q_t", native.critic_targets, loss.target_qvalue_network_params)):
        for i in range(2):
            for name, p in online.head_state(i).items():
                a[f"{tag}{i + 1}.{name}"], b[f"{tag}{i + 1}.{name}"] = p, stacked.get(_q_key(name))[i]
    return a, b


def _assert_params_close(native, trl):
    a, b = _flat(native, trl)
    assert a.keys() == b.keys() and len(a) == 7 + 6 * 5
    for k in a:
        torch.testing.assert_close(b[k].detach(), a[k].detach(), atol=TOL, rtol=0, msg=lambda m: f"{k}: {m}")


@needs_torchrl
@pytest.mark.parametrize("beta", [3.0, 40.0], ids=["beta=3", "beta=40 (clipped weights)"])
def test_same_losses_and_steps_as_the_native_oracle_with_copied_weights(beta):
    """Four steps on the same batch: the value, Q and actor losses and every parameter (actor MLP and
    log-std, V, both Q nets, their targets) agree to 1e-5 after each step, and so do V and the deployed
    action. beta = 40 pushes part of the batch past the clip at 100 (checked; 28 % of it), so the clip is
    compared too. Observed on this CPU: losses within 2e-7 (beta 3) and 8e-6 on an actor loss of ~110
    (beta 40, 7e-8 relative), parameters within 9e-8."""
    native, trl = _pair(beta=beta)
    _assert_params_close(native, trl)
    batch = _batch()
    signals = {"shaped": batch.rewards - 0.7 * batch.costs}
    if beta > 3:
        obs = native.normalise(batch.obs)
        with torch.no_grad():
            adv = torch.minimum(*native.twins(obs, batch.actions, target=True)["shaped"]) - native.values["shaped"](obs).squeeze(-1)
        assert 0 < float((torch.exp(beta * adv) > 100).float().mean()) < 1
    start = {k: p.detach().clone() for k, p in _flat(native, trl)[0].items()}
    for step in range(4):
        out_n = native.update(batch, signals, {"shaped": 1.0})
        out_t = trl.update(batch, signals, {"shaped": 1.0})
        assert out_t.keys() == out_n.keys() == {"critic_loss", "value_loss", "actor_loss"}
        for k in out_n:  # 1e-5, or 1e-6 relative for the clipped actor loss (~100, where float32 steps are ~1e-5)
            assert float(out_t[k]) == pytest.approx(float(out_n[k]), abs=TOL, rel=TOL / 10), (step, k)
        _assert_params_close(native, trl)
    assert native.updates == trl.updates == 4
    assert trl.value(batch.obs, "shaped") == pytest.approx(native.value(batch.obs, "shaped"), abs=TOL)
    torch.testing.assert_close(trl.act(batch.obs), native.act(batch.obs), atol=TOL, rtol=0)
    # Every group of weights moved by much more than the tolerance, so the agreement is not vacuous.
    now = {k: p.detach() for k, p in _flat(native, trl)[0].items()}
    for group in ("actor.net", "actor.log_std", "v.", "q1.", "q2.", "q_t1.", "q_t2."):
        moved = max(float((now[k] - start[k]).abs().max()) for k in now if k.startswith(group))
        assert moved > 10 * TOL, group


@needs_torchrl
def test_same_generator_gives_the_native_initial_weights():
    kw = dict(hidden=HIDDEN, iql_actor="gaussian")
    native = IQLOracle(OBS, ACT, ["shaped"], torch.Generator().manual_seed(4), **kw)
    trl = _trl()(OBS, ACT, ["shaped"], torch.Generator().manual_seed(4), **kw)
    for a, b in zip(*(d.values() for d in _flat(native, trl))):
        assert torch.equal(a, b)


# ---------------------------------------------------------------- inside O3SRL

def _o3srl(overrides, steps=60, data=None):
    return train_o3srl({"oracle": "torchrl_iql", "iql_actor": "gaussian", "critic_mode": "single", **overrides}, 5.0,
                       steps, data)


@needs_torchrl
@pytest.mark.parametrize("overrides", [{}, {"warm_start": False, "steps_per_round": 20},
                                       {"output_policy": "uniform_mixture", "mixture_snapshots": 3}],
                         ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "defaults")
def test_o3srl_trains_and_logs_rounds(overrides):
    algo = _o3srl(overrides)
    cfg = algo.config
    assert isinstance(algo.oracle, _trl()) and algo.oracle.updates == 60
    assert len(algo.round_log) == 60 // cfg.steps_per_round
    for entry in algo.round_log:
        assert 0.0 <= entry["feedback"] <= 1.0
    algo.begin_episode(0)
    action = algo.act(np.zeros(4, dtype=np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)


@needs_torchrl
def test_checkpoint_round_trip_continues_identically():
    data = synthetic_data()
    a = _o3srl({}, steps=30, data=data)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    b = algorithms.get("o3srl")(a.config, a.ctx, a.seed)
    b.prepare(data)
    b.load_state_dict(state)
    gen_a, gen_b = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    for _ in range(12):  # crosses a round end
        assert a.update(data.sample(64, gen_a)) == b.update(data.sample(64, gen_b))
    assert a.oracle.updates == b.oracle.updates == 42
    for (k, x), y in zip(a.oracle.loss.state_dict().items(), b.oracle.loss.state_dict().values()):
        assert torch.equal(x, y), k
    obs = np.ones(4, dtype=np.float32)
    assert np.array_equal(a.act(obs), b.act(obs))
    assert a.oracle.value(data.obs[:50], "shaped") == b.oracle.value(data.obs[:50], "shaped")


@needs_torchrl
@pytest.mark.parametrize("overrides", [{"critic_mode": "separate"}, {"arm_feedback": "split_critics"},
                                       {"lambda_learner": "ogd"}])
def test_unsupported_critic_sets_fail_naming_the_supported_switches(overrides):
    with pytest.raises(ValueError, match="critic_mode = 'single' with arm_feedback = 'lagrangian_critic'"):
        _o3srl(overrides, steps=1)


@needs_torchrl
def test_deterministic_actor_is_refused_naming_the_setting():
    with pytest.raises(ValueError, match="set iql_actor = 'gaussian'"):
        train_o3srl({"oracle": "torchrl_iql", "critic_mode": "single"}, 5.0, 1)


def test_registered_and_validated():
    assert "torchrl_iql" in ORACLES and ORACLES["torchrl_iql"].options == IQLOracle.options
    cfg = make_config(algorithms.get("o3srl").Config,
                      {"oracle": "torchrl_iql", "iql_actor": "gaussian", "critic_mode": "single"})
    assert cfg.oracle == "torchrl_iql"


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
        cfg = make_config(cls.Config, {"oracle": "torchrl_iql", "iql_actor": "gaussian", "critic_mode": "single"})
        algo = cls(cfg, TaskContext("S", 4, 2, 50, 5.0), 0)
        try:
            algo.prepare(data)
        except ImportError as err:
            print("ERROR:", err)
    """)
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "ERROR: oracle 'torchrl_iql' needs TorchRL: pip install 'o3bench[torchrl]'" in run.stdout
