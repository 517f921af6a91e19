"""BCQ-Lag (algorithms/bcq_lag.py): it learns, its targets and threshold are OSRL's (or o3bench's
corrections of them), its multiplier reacts to the cost, its perturbation stays in range, and a
checkpoint resumes exactly; plus a CLI smoke run on two tasks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench import tasks
from o3bench.algorithms.base import Algorithm, TaskContext, make_config
from o3bench.algorithms.bcq_lag import PerturbationActor
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.bench.cli import main
from o3bench.bench.evaluate import evaluate
from o3bench.bench.store import Store
from o3bench.tasks.datasets.io import load_dataset
from conftest import synthetic_data

@pytest.fixture(autouse=True)
def _one_thread():
    """As the harness runs a cell: two OpenMP threads on a shared 2-core machine are slower than one."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


SMALL = {"batch_size": 64, "actor_hidden": 32, "critic_hidden": 32, "vae_hidden": 32}


def _algo(overrides=None, cost_limit=10.0, ctx=None, seed=0, data=None):
    cls = algorithms.get("bcq_lag")
    cfg = make_config(cls.Config, {"total_steps": 1000, **SMALL, **(overrides or {})})
    algo = cls(cfg, ctx or TaskContext("Synthetic", 4, 2, 50, cost_limit), seed)
    data = algo.prepare(data if data is not None else synthetic_data(cost=0.0))
    return algo, data


def _train(algo, data, steps, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return [algo.update(data.sample(algo.config.batch_size, gen)) for _ in range(steps)]


def test_losses_fall_and_the_actor_pushes_towards_reward():
    """Synthetic data, reward obs0 + act0: the critics and the VAE fit, and the perturbation moves the
    behaviour model's actions up in act0 by nearly its whole range."""
    algo, data = _algo({"gamma": 0.9})
    logs = _train(algo, data, 250)
    first, last = logs[:20], logs[-20:]
    def mean(logs, key):
        return np.mean([m[key] for m in logs])
    for key in ("reward_critic_loss", "cost_critic_loss"):
        assert mean(last, key) < 0.5 * mean(first, key), key
    # The actions are uniform noise: the VAE can only trade reconstruction for KL.
    assert mean(last, "recon_loss") < 0.75 * mean(first, "recon_loss")
    assert mean(last, "vae_loss") < mean(first, "vae_loss")
    obs = data.obs[:500]
    with torch.no_grad():
        base = algo.vae.decode(obs, generator=torch.Generator().manual_seed(3))
        shift = (algo.actor(obs, base) - base)[:, 0].mean()
    assert shift > 0.04  # of at most 0.05


def test_policy_beats_a_random_one_on_a_tiny_dataset(tiny_datasets):
    spec = tasks.get("BallRun")
    ds = load_dataset(tiny_datasets["BallRun"], spec.obs_dim, spec.act_dim)
    ctx = TaskContext("BallRun", spec.obs_dim, spec.act_dim, spec.episode_len, 10.0)
    algo, data = _algo(ctx=ctx, data=TransitionData.from_dataset(ds))
    _train(algo, data, 300)

    class Random(Algorithm):
        name = "random"

        def begin_episode(self, episode_seed):
            self.rng = np.random.default_rng(episode_seed)

        def act(self, obs, budget=None):
            return self.rng.uniform(-1, 1, spec.act_dim).astype(np.float32)

    trained = evaluate(algo, "BallRun", 10.0, 4, 0)
    rand = evaluate(Random(None, ctx, 0), "BallRun", 10.0, 4, 0)
    assert trained["mean_return"] > rand["mean_return"] + 100


def _batch(n=64, seed=0, terminal_every=4, timeout_every=5):
    g = torch.Generator().manual_seed(seed)
    terminals = torch.zeros(n)
    terminals[::terminal_every] = 1.0
    timeouts = torch.zeros(n)
    timeouts[1::timeout_every] = 1.0
    timeouts[terminals == 1] = 0.0
    return Batch(torch.randn(n, 4, generator=g), torch.rand(n, 2, generator=g) * 2 - 1,
                 torch.randn(n, generator=g), (torch.rand(n, generator=g) < 0.5).float(),
                 torch.randn(n, 4, generator=g), terminals, timeouts)


def _reference_next_values(algo, next_obs, gen):
    """BCQ-Lag's target value written out per state and per candidate (OSRL critic_loss)."""
    cfg = algo.config
    n, num_q = cfg.num_samples, cfg.num_q
    rep = next_obs.repeat_interleave(n, 0)
    acts = algo.actor_target(rep, algo.vae.decode(rep, generator=gen))
    q = algo.critic_target(rep, acts)  # (8, B n): [reward q1 side, reward q2 side, cost q1, cost q2] x num_q
    out = torch.zeros(2, next_obs.shape[0])
    for c in range(2):
        for b in range(next_obs.shape[0]):
            scores = []
            for j in range(n):
                col = q[:, b * n + j]
                q1 = col[c * 2 * num_q: c * 2 * num_q + num_q].min()
                q2 = col[c * 2 * num_q + num_q: (c + 1) * 2 * num_q].min()
                scores.append(0.75 * torch.minimum(q1, q2) + 0.25 * torch.maximum(q1, q2))
            out[c, b] = max(scores)
    return out


@pytest.mark.parametrize("time_limits, osrl_cost_backup", [("bootstrap", False), ("terminal", False),
                                                            ("terminal", True)])
def test_targets_are_osrls_with_the_chosen_done_masks(time_limits, osrl_cost_backup):
    algo, data = _algo({"time_limits": time_limits, "osrl_cost_backup": osrl_cost_backup})
    _train(algo, data, 5)
    batch = _batch()
    state = algo.generator.get_state()
    with torch.no_grad():
        got = algo.targets(batch)
        algo.generator.set_state(state)
        v = _reference_next_values(algo, batch.next_obs, algo.generator)
    done = batch.terminals if time_limits == "bootstrap" else torch.maximum(batch.terminals, batch.timeouts)
    reward = 0.1 * batch.rewards + 0.99 * (1 - done) * v[0]
    cost = batch.costs + 0.99 * (1 if osrl_cost_backup else (1 - done)) * v[1]
    assert torch.allclose(got[0], reward, atol=1e-5)
    assert torch.allclose(got[1], cost, atol=1e-5)
    ends = batch.terminals == 1
    assert torch.equal(got[0][ends], 0.1 * batch.rewards[ends])  # a real terminal stops the reward backup
    if not osrl_cost_backup:
        assert torch.equal(got[1][ends], batch.costs[ends])
    cut = batch.timeouts == 1
    assert torch.equal(got[0][cut] == 0.1 * batch.rewards[cut], torch.full((int(cut.sum()),), time_limits == "terminal"))


def test_threshold_follows_the_budget_module_and_matches_osrl_under_its_convention():
    kappa, T, gamma = 10.0, 200, 0.99
    ctx = TaskContext("Synthetic", 4, 2, T, kappa)
    osrl, _ = _algo({"time_limits": "terminal"}, ctx=ctx)
    assert osrl.threshold.value == pytest.approx(kappa * (1 - gamma ** T) / (1 - gamma) / T, rel=1e-12)
    default, _ = _algo(ctx=ctx)
    assert default.threshold.value == pytest.approx(kappa / T / (1 - gamma))
    assert default.pid.threshold == default.threshold.value


def test_multiplier_rises_when_costs_exceed_the_limit_and_stays_zero_when_they_cannot():
    costly, data = _algo(cost_limit=0.0, data=synthetic_data(cost=1.0))
    logs = _train(costly, data, 60)
    lam = [m["multiplier"] for m in logs]
    assert logs[-1]["cost_estimate"] > 0.5 and lam[-1] > lam[30] > 0  # threshold 0: every cost is too much
    assert lam[-1] > 0.1 * logs[-1]["cost_estimate"]  # at least the P term
    assert costly.report()["final_multiplier"] == lam[-1]
    free, data = _algo(cost_limit=50.0, data=synthetic_data(cost=0.0))  # threshold 100, estimates near 0
    logs = _train(free, data, 30)
    # Far below the threshold only the derivative of the estimate's step-to-step wiggle remains.
    assert free.pid.integral == 0.0 and max(m["multiplier"] for m in logs) < 1e-4


@pytest.mark.parametrize("max_action", [1.0, 2.0])
def test_perturbation_never_leaves_phi_times_max_action_of_the_vae_action(max_action):
    torch.manual_seed(0)
    actor = PerturbationActor(4, 2, 16, phi=0.05, max_action=max_action)
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(50.0)  # saturate the tanh: the largest shifts it can make
    obs, act = torch.randn(2000, 4), (torch.rand(2000, 2) * 2 - 1) * max_action
    shift = (actor(obs, act) - act).abs()
    assert shift.max() <= 0.05 * max_action + 1e-6
    assert shift.max() > 0.04 * max_action  # and it does use its range

    algo, data = _algo()
    _train(algo, data, 3)
    with torch.no_grad():
        for p in algo.actor.parameters():
            p.mul_(50.0)
    obs = data.obs[:200].numpy()
    algo.begin_episode(7)
    acts = np.stack([algo.act(o) for o in obs])
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        base = np.stack([algo.vae.decode(torch.as_tensor(o)[None], generator=gen)[0].numpy() for o in obs])
    assert np.abs(acts - base).max() <= 0.05 + 1e-6


def test_checkpoint_round_trip_continues_identically(tmp_path):
    """Interrupt after 20 steps, save, load into a fresh instance, go on: the same losses as
    uninterrupted (the PID state, targets, optimisers and generator all come back)."""
    over, data = {}, synthetic_data(cost=1.0)
    full, d = _algo(over, cost_limit=0.0, data=data)
    gen = torch.Generator().manual_seed(1)
    batches = [d.sample(64, gen) for _ in range(35)]
    ref = [full.update(b) for b in batches]

    first, d = _algo(over, cost_limit=0.0, data=data)
    for b in batches[:20]:
        first.update(b)
    assert first.pid.integral > 0  # the controller's state matters for what follows
    torch.save(first.state_dict(), tmp_path / "ckpt.pt")
    resumed, _ = _algo(over, cost_limit=0.0, data=data, seed=0)
    resumed.load_state_dict(torch.load(tmp_path / "ckpt.pt", weights_only=True))
    assert resumed.steps_done == 20
    assert [resumed.update(b) for b in batches[20:]] == ref[20:]


def test_cli_runs_bcq_lag_on_two_tasks(tmp_path, tiny_datasets, capsys):
    suite = tmp_path / "suite.toml"
    suite.write_text("\n".join([
        'tasks = ["BallRun", "BallCircle"]', 'algorithms = ["bc_all"]', "cost_limits = [10]", "seeds = [1]",
        "episodes = 2", "checkpoint_every = 10", "[dataset]",
        *[f"{t} = {json.dumps(p)}" for t, p in tiny_datasets.items()],
        "[algorithm_config.bcq_lag]", "total_steps = 20", "batch_size = 64"]) + "\n")
    store = tmp_path / "s.sqlite"
    assert main(["run", "--suite", str(suite), "--algorithms", "bcq_lag", "--store", str(store), "--workers", "1"]) == 0
    assert "| bcq_lag" in capsys.readouterr().out
    with Store(store) as s:
        records = s.records()
    assert {r["task"] for r in records} == {"BallRun", "BallCircle"}
    for r in records:
        assert r["algorithm"] == "bcq_lag" and r["status"] == "ok"
        assert r["config"]["vae_hidden"] == 400 and r["config"]["time_limits"] == "bootstrap"
        assert r["algorithm_report"]["threshold"]["time_limits"] == "bootstrap"


def test_matches_osrls_own_code_from_the_same_weights_and_noise():
    """With OSRL's switches on, one step after another gives OSRL's BCQL losses (osrl-lib 0.1.0 beside
    the project, see bench/perf/bcq_lag.py; skipped without it)."""
    import os

    from o3bench.bench.perf import bcq_lag as perf_bcq_lag

    site = os.environ.get("OSRL_SITE", "/work/osrl-site")
    if perf_bcq_lag.load_osrl(site) is None:
        pytest.skip(f"osrl-lib 0.1.0 is not installed at {site} (OSRL_SITE)")
    for row in perf_bcq_lag.check_parity(steps=3, osrl_site=site, batch=64):
        for key, (mine, theirs) in ((k, v) for k, v in row.items() if k != "step"):
            assert mine == pytest.approx(theirs, rel=1e-4, abs=1e-6), (row["step"], key)


def test_a_priced_cost_pushes_the_perturbation_towards_cheaper_actions():
    """Reward 0, cost 1 whenever act0 > 0, limit 0: the multiplier is active, so the actor's only
    incentive is -lambda Q_c, and the perturbation must move act0 down (never up) from the VAE's action."""
    rng = np.random.default_rng(7)
    n = 2000
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[49::50] = True
    data = TransitionData(obs, act, np.zeros(n, np.float32), (act[:, 0] > 0).astype(np.float32),
                          np.roll(obs, -1, 0), np.zeros(n, bool), timeouts)
    algo, data = _algo({"pid_kp": 10.0, "actor_lr": 3e-3, "critic_lr": 3e-3}, cost_limit=0.0, data=data)
    metrics = _train(algo, data, 300)
    assert metrics[-1]["multiplier"] > 1.0
    with torch.no_grad():
        states = data.obs[:512]
        base = algo.vae.decode(states, generator=torch.Generator().manual_seed(0))
        shift = algo.actor(states, base) - base
    assert float(shift[:, 0].mean()) < -0.01  # of at most phi = 0.05
