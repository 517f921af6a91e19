"""CCAC (algorithms/ccac.py): the hindsight budgets are the cost-to-go, the actor spends less when the
budget is small, the OOD term raises Q_c where the classifier flags, the multipliers move the right
way under either budget comparison, the backups follow the time-limit rule, and a checkpoint (in the
warm-up or after it) resumes exactly; plus a short run on a real task's dataset and one grid cell."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench.algorithms.base import BudgetState, NonFiniteLoss, TaskContext, make_config
from o3bench.algorithms.core.budget import cost_threshold
from o3bench.algorithms.core.sampling import Batch, TransitionData
from conftest import synthetic_data

SMALL = {"batch_size": 64, "actor_hidden": 32, "critic_hidden": 32, "cvae_hidden": 32, "latent_dim": 8,
         "classifier_hidden": 32, "multiplier_hidden": 32}


def _algo(overrides=None, data=None, ctx=None, seed=0, total_steps=100):
    cls = algorithms.get("ccac")
    cfg = make_config(cls.Config, {"total_steps": total_steps, **SMALL, **(overrides or {})})
    algo = cls(cfg, ctx or TaskContext("Synthetic", 4, 2, 50, 10.0), seed)
    data = algo.prepare(data if data is not None else synthetic_data(cost=1.0))
    return algo, data


def _train(algo, data, steps, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return [algo.update(data.sample(algo.config.batch_size, gen)) for _ in range(steps)]


def conflict_data(n_ep=100, T=20, reward=10.0, seed=0):
    """Reward and cost conflict: act0 > 0 earns ``reward`` and costs 1, act0 < 0 earns and costs
    nothing. Every other episode is all costly (κ_t = T − t), the rest all cheap (κ_t = 0)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n_ep * T, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n_ep * T, 2)).astype(np.float32)
    costly = np.repeat(np.arange(n_ep) % 2 == 1, T)
    act[:, 0] = np.where(costly, np.abs(act[:, 0]), -np.abs(act[:, 0]))
    timeouts = np.zeros(n_ep * T, dtype=bool)
    timeouts[T - 1::T] = True
    return TransitionData(obs, act, reward * costly.astype(np.float32), costly.astype(np.float32),
                          np.roll(obs, -1, 0), np.zeros(n_ep * T, dtype=bool), timeouts)


# ---------------------------------------------------------------- hindsight relabelling

def test_relabelled_kappa_is_the_cost_to_go_of_each_transitions_own_episode():
    # Three episodes: one ends at a terminal, one at a timeout, the last at the end of the data.
    costs = np.array([1, 0, 2, 1,   0, 0, 3,   1, 1], dtype=np.float32)
    terminals = np.array([0, 0, 0, 1,   0, 0, 0,   0, 0], dtype=bool)
    timeouts = np.array([0, 0, 0, 0,   0, 0, 1,   0, 0], dtype=bool)
    n = len(costs)
    obs = np.arange(n, dtype=np.float32)[:, None].repeat(4, 1)
    data = TransitionData(obs, np.zeros((n, 2)), np.zeros(n), costs, obs, terminals, timeouts)
    expected = np.array([4, 3, 3, 1,   3, 3, 3,   2, 1], dtype=np.float64)
    assert np.array_equal(data.cost_to_go(), expected)

    algo, labelled = _algo(data=data)
    assert torch.equal(labelled.labels["kappa"], torch.tensor(expected, dtype=torch.float32))
    assert torch.equal(labelled.labels["next_kappa"], torch.tensor(expected - costs, dtype=torch.float32))
    # A sampled batch carries the labels of the rows it drew (obs[:, 0] is the row's index).
    batch = labelled.sample(64, torch.Generator().manual_seed(0))
    rows = batch.obs[:, 0].long()
    assert torch.equal(batch.labels["kappa"], torch.tensor(expected, dtype=torch.float32)[rows])
    assert torch.equal(batch.labels["kappa"] - batch.labels["next_kappa"], batch.costs)
    # The networks read κ over the largest hindsight budget (4 here).
    assert algo.kappa_scale == 4.0


def test_labels_survive_a_subset_and_the_batch_stream_is_unchanged():
    data = synthetic_data(n=200, cost=1.0, episode=20)
    labelled = data.with_labels(k=data.cost_to_go())
    a = data.sample(32, torch.Generator().manual_seed(3))
    b = labelled.sample(32, torch.Generator().manual_seed(3))
    assert torch.equal(a.obs, b.obs) and a.labels == {}
    mask = np.arange(200) >= 100
    sub = labelled.subset(mask)
    assert torch.equal(sub.labels["k"], labelled.labels["k"][100:])
    with pytest.raises(ValueError, match="rows"):
        data.with_labels(k=np.zeros(3))


# ---------------------------------------------------------------- the budget conditions the policy

@pytest.fixture(scope="module")
def conflict_model():
    """A small CCAC trained 500 steps (100 warm-up) on the conflict data. The multipliers are capped at
    e (log λ <= 1) and learn fast: at κ = 0 every softplus Q_c exceeds the budget, so λ3(0) saturates,
    and an uncapped λ3 = e^5 there swamps the reward gradient everywhere in so short a run."""
    torch.set_num_threads(1)
    over = {"batch_size": 128, "actor_hidden": 64, "critic_hidden": 64, "cvae_hidden": 64, "classifier_hidden": 64,
            "latent_dim": 8, "multiplier_hidden": 64, "warmup_fraction": 0.2, "gamma": 0.9, "time_limits": "terminal",
            "actor_lr": 1e-3, "multiplier_lr": 1e-2, "log_multiplier_max": 1.0}
    cls = algorithms.get("ccac")
    algo = cls(make_config(cls.Config, {"total_steps": 500, **over}), TaskContext("Conflict", 4, 2, 20, 5.0), 0)
    data = algo.prepare(conflict_data())
    logs = _train(algo, data, 500)
    return algo, data, logs


def _mean_act0(algo, obs, remaining):
    return float(np.mean([algo.act(o, BudgetState(0, 20.0 - remaining, 20.0, 20))[0] for o in obs]))


def test_a_small_budget_makes_the_actor_choose_the_cheaper_action(conflict_model):
    algo, data, _ = conflict_model
    obs = data.obs[:200].numpy()
    act0 = {k: _mean_act0(algo, obs, k) for k in (0.0, 10.0, 20.0)}
    assert act0[0.0] < act0[10.0] < act0[20.0]
    # Measured (seed 0): -0.50 at kappa 0, +0.20 at 10, +0.69 at 20. Seed 2 separates as clearly; seed 1
    # only weakly in 500 steps (-0.94, -0.90, -0.87): a short run, the ordering is what must hold.
    assert act0[20.0] - act0[0.0] > 0.5
    # The policy reads the remaining budget, clipped at 0 once it is spent.
    o = obs[0]
    over = algo.act(o, BudgetState(5, 25.0, 20.0, 20))
    assert np.array_equal(over, algo.act(o, BudgetState(5, 20.0, 20.0, 20)))
    assert not np.array_equal(over, algo.act(o, BudgetState(5, 0.0, 20.0, 20)))


def test_lambda3_is_high_where_the_policys_cost_estimate_exceeds_the_budget(conflict_model):
    algo, _, _ = conflict_model
    lam = algo.multipliers_at([0.0, 20.0])["lambda3"]
    # At kappa 0 every softplus Q_c exceeds the budget; at 20 none reaches it (gamma 0.9: Q_c <= 10).
    assert lam[0] > 1.0 > 1e-3 > lam[1]


# ---------------------------------------------------------------- the OOD term

def test_the_ood_term_raises_the_cost_estimate_on_flagged_decoded_samples():
    data = conflict_data(n_ep=40)
    over = {"warmup_fraction": 0.5, "gamma": 0.9}
    with_term, d1 = _algo(over, data=data, total_steps=160)
    without, d2 = _algo({**over, "ood_weight": 0.0}, data=data, total_steps=160)
    logs = _train(with_term, d1, 160)
    _train(without, d2, 160)
    assert max(m["ood_fraction"] for m in logs[80:]) > 0.1  # the classifier does flag samples

    def flagged_qc(algo):
        kappa = d1.labels["kappa"][:512]
        algo.generator.manual_seed(5)
        s, a, mask = with_term.ood_samples(kappa)  # the same samples for both models
        with torch.no_grad():
            qc = algo._split(algo.critic(torch.cat([s, algo._norm(kappa)], -1), a))[1]
        return float((qc * mask).sum() / mask.sum())

    assert flagged_qc(with_term) > flagged_qc(without) + 0.1


# ---------------------------------------------------------------- multipliers

def budget_data(budgets=(2.0, 15.0, 45.0), n_ep=10, T=50, seed=0):
    """Episodes whose whole cost falls on their last step, rotating through ``budgets``: every
    transition's hindsight κ is one of them (the last step's κ_{t+1} is 0)."""
    rng = np.random.default_rng(seed)
    n = n_ep * T
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    costs = np.zeros(n, np.float32)
    costs[T - 1::T] = np.resize(np.asarray(budgets, np.float32), n_ep)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[T - 1::T] = True
    return TransitionData(obs, rng.uniform(-1, 1, size=(n, 2)), np.zeros(n), costs, np.roll(obs, -1, 0),
                          np.zeros(n, dtype=bool), timeouts)


def _softplus_inverse(y):
    return y + math.log(-math.expm1(-y))


def _pinned_cost_model(kappa, **overrides):
    """Every transition's budget is κ, Q_c is pinned at 5 everywhere and every decoded sample is flagged."""
    algo, data = _algo({"warmup_fraction": 0.0, "gamma": 0.9, "critic_lr": 0.0, "classifier_lr": 0.0,
                        "multiplier_lr": 3e-3, **overrides}, data=budget_data(budgets=(kappa,)))
    q = algo.config.num_q
    with torch.no_grad():
        for critic in (algo.critic, algo.critic_target):
            critic.out.weight[q:] = 0.0
            critic.out.bias[q:] = _softplus_inverse(5.0)
        algo.classifier[-1].weight.zero_()
        algo.classifier[-1].bias.fill_(20.0)
    return algo, data


@pytest.mark.parametrize("multiplier_steps", ["joint", "osrl"])
@pytest.mark.parametrize("qc_budget", ["undiscounted", "matched"])
@pytest.mark.parametrize("kappa", [2.0, 15.0, 45.0])
def test_multipliers_move_towards_the_constraint_under_either_budget_comparison(qc_budget, kappa, multiplier_steps):
    """Every transition's budget is κ, Q_c is pinned at 5 everywhere and every decoded sample is
    flagged: λ3(κ) must rise exactly where the threshold lies below 5 (the policy overspends) and
    λ1(κ) exactly where it lies above (the OOD estimate is too low). The threshold is κ (OSRL) or
    the budget module's value, here 0.2 κ (T 50, γ 0.9, bootstrap), so κ = 15 flips between them."""
    algo, data = _pinned_cost_model(kappa, qc_budget=qc_budget, multiplier_steps=multiplier_steps)
    factor = 1.0 if qc_budget == "undiscounted" else cost_threshold(1.0, 0.9, 50).value
    assert algo.qc_factor == pytest.approx(factor) and (qc_budget == "undiscounted" or factor == pytest.approx(0.2))
    before = algo.multipliers_at([kappa])
    logs = _train(algo, data, 20)
    after = algo.multipliers_at([kappa])
    assert logs[-1]["qc_pi"] == pytest.approx(5.0, abs=1e-3) and logs[-1]["ood_fraction"] == 1.0
    overspends = 5.0 > factor * kappa
    assert (after["lambda3"][0] > before["lambda3"][0]) == overspends
    assert (after["lambda1"][0] > before["lambda1"][0]) == (not overspends)


def test_osrl_s_two_multiplier_steps_move_both_nets_faster_than_one_joint_step():
    """OSRL steps its one multiplier Adam twice per update, once per loss: each net gets its own
    gradient once and a zero gradient once, and Adam moves it by its momentum on the zero one too.
    Under a constant pull (κ = 2 below the pinned Q_c = 5: λ3 up, λ1 down) both multipliers then
    travel farther than under one step on the summed losses, and Adam counts two steps an update."""
    moved = {}
    for mode in ("joint", "osrl"):
        algo, data = _pinned_cost_model(2.0, multiplier_steps=mode)
        before = algo.multipliers_at([2.0])
        _train(algo, data, 20)
        after = algo.multipliers_at([2.0])
        moved[mode] = (after["lambda3"][0] - before["lambda3"][0], before["lambda1"][0] - after["lambda1"][0])
        steps = {int(st["step"]) for st in algo.multiplier_opt.state.values()}
        assert steps == {20 if mode == "joint" else 40}
    assert all(m > 0 for m in moved["joint"])
    assert moved["osrl"][0] > 1.2 * moved["joint"][0] and moved["osrl"][1] > 1.1 * moved["joint"][1]


def test_log_multipliers_are_clamped_but_keep_their_gradient():
    algo, _ = _algo()
    with torch.no_grad():
        algo.multipliers.out.bias.fill_(50.0)
    log_lam = algo.log_multipliers(torch.tensor([1.0, 3.0]))
    assert torch.all(log_lam == 5.0)
    log_lam.sum().backward()
    assert algo.multipliers.out.bias.grad.abs().sum() > 0  # a saturated multiplier can come back


# ---------------------------------------------------------------- classifier and CVAE

def test_classifier_reference_is_batch_zero_for_osrl_and_a_permutation_by_default():
    kappa = torch.arange(64, dtype=torch.float32)
    first, _ = _algo({"classifier_reference": "first"})
    assert torch.equal(first.classifier_reference(kappa), torch.zeros(64))
    mine, _ = _algo()
    ref = mine.classifier_reference(kappa)
    assert torch.equal(ref.sort().values, kappa) and not torch.equal(ref, kappa)


def test_decoded_samples_stay_in_the_data_range():
    algo, data = _algo(total_steps=30)
    _train(algo, data, 30)
    with torch.no_grad():
        for p in algo.cvae.decoder.parameters():
            p.mul_(20.0)  # push the decoder far out of range
        sa = algo.cvae.decode(torch.rand(2000, 1), generator=torch.Generator().manual_seed(0))
    lo, hi = torch.cat([data.obs, data.actions], -1).amin(0), torch.cat([data.obs, data.actions], -1).amax(0)
    assert torch.all(sa >= lo) and torch.all(sa <= hi)
    assert torch.any(sa == hi) or torch.any(sa == lo)


# ---------------------------------------------------------------- backups

def _batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    terminals = torch.zeros(n)
    terminals[::4] = 1.0
    timeouts = torch.zeros(n)
    timeouts[1::5] = 1.0
    timeouts[terminals == 1] = 0.0
    kappa = torch.randint(0, 20, (n,), generator=g).float()
    costs = (torch.rand(n, generator=g) < 0.5).float()
    return Batch(torch.randn(n, 4, generator=g), torch.rand(n, 2, generator=g) * 2 - 1, torch.randn(n, generator=g),
                 costs, torch.randn(n, 4, generator=g), terminals, timeouts,
                 {"kappa": kappa + costs, "next_kappa": kappa})


@pytest.mark.parametrize("time_limits", ["bootstrap", "terminal"])
def test_backups_use_the_next_budget_and_the_time_limit_rule(time_limits):
    algo, data = _algo({"time_limits": time_limits, "warmup_fraction": 0.0})
    _train(algo, data, 3)
    batch = _batch()
    state = algo.generator.get_state()
    got = algo.targets(batch)
    algo.generator.set_state(state)
    with torch.no_grad():
        nxt = torch.cat([batch.next_obs, (batch.labels["next_kappa"] / algo.kappa_scale)[:, None]], -1)
        q = algo.critic_target(nxt, algo.actor(nxt, generator=algo.generator))
    vr, vc = q[:4].min(0).values, q[4:].min(0).values
    done = batch.terminals if time_limits == "bootstrap" else torch.maximum(batch.terminals, batch.timeouts)
    assert torch.allclose(got[0], 0.1 * batch.rewards + 0.99 * (1 - done) * vr, atol=1e-6)
    assert torch.allclose(got[1], batch.costs + 0.99 * (1 - done) * vc, atol=1e-6)
    cut = batch.timeouts == 1
    assert torch.equal(got[1][cut] == batch.costs[cut], torch.full((int(cut.sum()),), time_limits == "terminal"))


# ---------------------------------------------------------------- checkpoints and failures

@pytest.mark.parametrize("interrupt_at", [10, 30], ids=["mid-warm-up", "joint-phase"])
def test_a_checkpoint_resumes_identically(tmp_path, interrupt_at):
    """40 steps, 20 of them warm-up: interrupted at 10 (inside the warm-up) or 30, saved, loaded into a
    fresh instance and continued, the losses and the final actions are those of the uninterrupted run."""
    over, data = {"warmup_fraction": 0.5}, synthetic_data(cost=1.0)
    full, d = _algo(over, data=data, total_steps=40)
    gen = torch.Generator().manual_seed(1)
    batches = [d.sample(64, gen) for _ in range(40)]
    ref = [full.update(b) for b in batches]
    assert "actor_loss" not in ref[19] and "actor_loss" in ref[20]

    first, _ = _algo(over, data=data, total_steps=40)
    for b in batches[:interrupt_at]:
        first.update(b)
    torch.save(first.state_dict(), tmp_path / "ckpt.pt")
    resumed, _ = _algo(over, data=data, total_steps=40, seed=0)
    resumed.load_state_dict(torch.load(tmp_path / "ckpt.pt", weights_only=True))
    assert resumed.steps_done == interrupt_at
    assert [resumed.update(b) for b in batches[interrupt_at:]] == ref[interrupt_at:]
    obs = d.obs[:20].numpy()
    budget = BudgetState(3, 2.0, 10.0, 50)
    assert np.array_equal(np.stack([resumed.act(o, budget) for o in obs]), np.stack([full.act(o, budget) for o in obs]))


def test_the_budget_scale_comes_back_with_the_checkpoint():
    algo, _ = _algo(data=synthetic_data(cost=1.0))  # cost-to-go up to 50
    other, _ = _algo(data=synthetic_data(cost=0.0))  # no cost at all: scale 1
    assert (algo.kappa_scale, other.kappa_scale) == (50.0, 1.0)
    other.load_state_dict(algo.state_dict())
    assert other.kappa_scale == 50.0


def test_a_nan_loss_raises_non_finite():
    algo, data = _algo({"warmup_fraction": 0.0})
    batch = data.sample(64, torch.Generator().manual_seed(0))
    batch.rewards[0] = float("nan")
    with pytest.raises(NonFiniteLoss):
        algo.update(batch)


def test_invalid_switches_fail_with_the_allowed_values():
    cls = algorithms.get("ccac")
    for key, bad in (("qc_budget", "discounted"), ("classifier_reference", "last"), ("time_limits", "never")):
        with pytest.raises(ValueError, match=key):
            make_config(cls.Config, {key: bad})
    with pytest.raises(ValueError, match="warmup_fraction"):
        make_config(cls.Config, {"warmup_fraction": 1.0})
    assert cls.cost_limit_in_training is False and "ccac" in algorithms.names()
    defaults = make_config(cls.Config)
    assert (defaults.total_steps, defaults.warmup_steps, defaults.batch_size) == (400_000, 200_000, 512)
    assert (defaults.actor_lr, defaults.multiplier_lr, defaults.critic_lr, defaults.cvae_lr,
            defaults.classifier_lr) == (1e-4, 1e-4, 1e-3, 1e-3, 1e-3)


# ---------------------------------------------------------------- real data

def test_a_short_run_on_a_real_tasks_dataset(tiny_datasets):
    from o3bench import tasks
    from o3bench.bench.evaluate import evaluate
    from o3bench.tasks.datasets.io import load_dataset

    spec = tasks.get("BallCircle")
    ds = load_dataset(tiny_datasets["BallCircle"], spec.obs_dim, spec.act_dim)
    ctx = TaskContext(spec.id, spec.obs_dim, spec.act_dim, spec.episode_len, 10.0)
    raw = TransitionData.from_dataset(ds)
    algo, data = _algo({"warmup_fraction": 0.5}, data=raw, ctx=ctx, total_steps=40)
    starts = raw.start_indices()
    kappa = data.labels["kappa"].numpy()
    assert np.allclose(kappa[starts], raw.episode_costs()[starts])  # κ_0 is the whole episode's cost
    assert algo.kappa_scale == max(1.0, float(raw.episode_costs().max()))
    logs = _train(algo, data, 40)
    assert all(np.isfinite(v) for m in logs for v in m.values()) and "actor_loss" in logs[-1]
    result = evaluate(algo, spec.id, 10.0, 1, 0)
    assert np.isfinite(result["mean_return"])


def test_one_grid_run_trains_once_and_evaluates_every_limit(tmp_path, tiny_datasets, capsys):
    from o3bench.bench.cli import main
    from o3bench.bench.store import Store

    suite = tmp_path / "suite.toml"
    suite.write_text("\n".join([
        'tasks = ["BallRun"]', 'algorithms = ["ccac"]', "cost_limits = [5, 20]", "seeds = [1]",
        "episodes = 1", "checkpoint_every = 10", "[dataset]",
        f"BallRun = {json.dumps(tiny_datasets['BallRun'])}",
        "[algorithm_config.ccac]", "total_steps = 20", "batch_size = 64", "cvae_hidden = 32",
        "classifier_hidden = 32", "multiplier_hidden = 32", "critic_hidden = 32", "actor_hidden = 32"]) + "\n")
    store = tmp_path / "s.sqlite"
    assert main(["run", "--suite", str(suite), "--store", str(store), "--workers", "1"]) == 0
    with Store(store) as s:
        records = s.records()
    assert sorted(r["cost_limit"] for r in records) == [5.0, 20.0]
    assert all(r["status"] == "ok" and r["algorithm_report"]["warmup_steps"] == 10 for r in records)
    assert len({r["checkpoint"]["file"] for r in records}) == 1  # one model for both limits


def test_published_per_task_budgets_apply_under_the_cells_own_options(tmp_path):
    """OSRL's ccac_configs.py: CarRun 100k + 100k at batch 1024, DroneCircle 300k + 300k, SwimmerVelocity
    reward_scale 0.01. A cell gets them unless its suite, ``--set`` or ``--steps`` says otherwise; other
    tasks keep the defaults, so their cells' keys do not move."""
    from o3bench.bench.cell import Cell
    from o3bench.bench.grid import build_cells

    car = Cell("ccac", "CarRun", 5.0, 1, {}).resolved_config()
    assert (car.total_steps, car.batch_size, car.warmup_steps) == (200_000, 1024, 100_000)
    drone = Cell("ccac", "DroneCircle", 5.0, 1, {}).resolved_config()
    assert (drone.total_steps, drone.batch_size, drone.warmup_steps) == (600_000, 512, 300_000)
    assert Cell("ccac", "SwimmerVelocity", 5.0, 1, {}).resolved_config().reward_scale == 0.01
    ball = Cell("ccac", "BallRun", 5.0, 1, {}).resolved_config()
    assert (ball.total_steps, ball.batch_size, ball.reward_scale) == (400_000, 512, 0.1)
    assert Cell("ccac", "CarRun", 5.0, 1, {"batch_size": 256}).resolved_config().batch_size == 256
    suite = tmp_path / "s.toml"
    suite.write_text('tasks = ["CarRun", "BallRun"]\nalgorithms = ["ccac"]\ncost_limits = [5]\nseeds = [1]\n'
                     '[algorithm_config.ccac]\nbatch_size = 64\n')
    cells = build_cells(str(suite), steps=30)
    assert {(c.task, c.resolved_config().total_steps, c.resolved_config().batch_size) for c in cells} == {
        ("CarRun", 30, 64), ("BallRun", 30, 64)}
    assert Cell("ccac", "CarRun", 5.0, 1, {}).config_hash != Cell("ccac", "CarRun", 5.0, 1, {"batch_size": 512}).config_hash
