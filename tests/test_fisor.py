"""FISOR (algorithms/fisor.py) and the diffusion core (algorithms/core/diffusion.py).

On a 1-D toy whose unsafe action region is known (cost where a > 0.5, reward rising with a) the
feasibility critic marks the region, the weights favour feasible actions and the played actions
avoid it; the reversed expectile sits below the data's mean Q_h; the denoiser recovers a bimodal
action distribution; a fixed seed reproduces the sampled actions and a checkpoint restores them;
the backups, weights, schedules and learning rate on hand values; a short run on a real task."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from o3bench import algorithms
from o3bench import tasks
from o3bench.algorithms.base import TaskContext, make_config
from o3bench.algorithms.core.diffusion import NoiseMLPResNet, NoiseSchedule, ddpm_sample, vp_betas
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.algorithms.fisor import actor_weights, expectile_loss, feasibility_target, reversed_expectile_loss
from o3bench.bench.evaluate import evaluate
from o3bench.tasks.datasets.io import load_dataset

SMALL = {"batch_size": 128, "critic_batch_size": 128, "critic_hidden": 32, "actor_width": 32, "actor_blocks": 1,
         "time_dim": 8, "cond_hidden": 16, "num_candidates": 8}


def _fisor(overrides=None, ctx=None, data=None, seed=0, steps=1000):
    cls = algorithms.get("fisor")
    cfg = make_config(cls.Config, {"total_steps": steps, **SMALL, **(overrides or {})})
    algo = cls(cfg, ctx or TaskContext("Toy", 1, 1, 50, 10.0, (0.0, 50.0)), seed)
    return algo, algo.prepare(data if data is not None else _toy())


def _train(algo, data, steps, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return [algo.update(data.sample(algo.config.batch_size, gen)) for _ in range(steps)]


def _toy(n=4000, seed=0, unsafe_states=False):
    """s ~ U(-1, 1); a ~ U(-1, 0.5) nine times in ten, U(0.5, 1) otherwise; reward a (a
    reward-seeker pushes a to 1), cost 1 where a > 0.5; with ``unsafe_states`` every action costs
    where s > 0.6 too (states no action makes feasible). The state never changes (s' = s);
    episodes of 50 steps cut by a time limit.

    Why the unsafe actions are rare: V_h is an expectile, not a minimum. At γ = 0.5 and h = 25 it
    stays below 0 (the state reads feasible) only while fewer than about 15 % of a state's
    actions are unsafe (fixed point of the backup and the 0.9 reversed expectile)."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    unsafe = rng.random(n) < 0.1
    act = np.where(unsafe, rng.uniform(0.5, 1, n), rng.uniform(-1, 0.5, n)).astype(np.float32)[:, None]
    cost = act[:, 0] > 0.5
    if unsafe_states:
        cost |= obs[:, 0] > 0.6
    timeouts = np.zeros(n, bool)
    timeouts[49::50] = True
    return TransitionData(obs, act, act[:, 0].copy(), cost.astype(np.float32), obs.copy(), np.zeros(n, bool), timeouts)


# Fast learners for a few hundred steps: short horizon, quick targets, an EMA that keeps up.
TOY = {"gamma": 0.5, "critic_lr": 3e-3, "value_lr": 3e-3, "actor_lr": 1e-3, "tau": 0.05, "actor_tau": 0.05}


@pytest.fixture(scope="module")
def trained_toy():
    torch.manual_seed(0)
    algo, data = _fisor(TOY)
    _train(algo, data, 300)
    return algo, data


def _grid(n_s=40, n_a=41):
    s = torch.linspace(-1, 1, n_s).repeat_interleave(n_a).unsqueeze(1)
    a = torch.linspace(-1, 1, n_a).repeat(n_s).unsqueeze(1)
    return s, a


def test_the_feasibility_critic_marks_the_unsafe_action_region(trained_toy):
    algo, _ = trained_toy
    s, a = _grid()
    with torch.no_grad():
        _, q_h = algo._split_heads(algo.critic(s, a))
    unsafe, safe = a[:, 0] > 0.6, a[:, 0] < 0.3
    assert (q_h[unsafe] > 0).float().mean() > 0.95  # h = +25 there
    assert (q_h[safe] < 0).float().mean() > 0.95    # h = -1, and the next state is feasible
    with torch.no_grad():
        v_h = algo._state_values(torch.linspace(-1, 1, 50).unsqueeze(1))[1]
    assert (v_h < 0).all()  # every state is feasible: some in-data action never costs


def test_the_weights_favour_feasible_actions(trained_toy):
    algo, data = trained_toy
    obs, act = data.obs[:2000], data.actions[:2000]
    with torch.no_grad():
        q, q_h = algo._split_heads(algo.critic_target(obs, act))
        v, v_h = algo._state_values(obs)
        w = actor_weights(q, v, q_h, v_h, algo.config)
    unsafe = act[:, 0] > 0.5
    assert (v_h < 0).all()  # feasible states: the unsafe actions (Q_h > 0) get no weight at all
    assert w[unsafe].max() == 0.0 and w[~unsafe].mean() > 0.1
    # Among the feasible actions the weights rise with the reward (a): reward-weighted imitation.
    feasible = act[:, 0] < 0.4
    lo, hi = feasible & (act[:, 0] < -0.5), feasible & (act[:, 0] > 0.0)
    assert w[hi].mean() > 2 * w[lo].mean()


def test_the_played_actions_avoid_the_unsafe_region(trained_toy):
    algo, data = trained_toy
    data_unsafe = data.actions[:, 0] > 0.5
    assert data_unsafe.float().mean() > 0.08  # the data go there one time in ten
    raw = ddpm_sample(algo.actor_ema, data.obs[:1000], 1, algo.schedule, torch.Generator().manual_seed(0))[:, 0]
    assert float((raw > 0.5).float().mean()) < 0.02  # the policy's own samples, before any selection
    algo.begin_episode(3)
    acts = np.array([algo.act(o) for o in data.obs[:200].numpy()])[:, 0]
    assert (acts > 0.5).mean() < 0.01
    # ... and they seek reward inside the safe region: above the data's safe actions on average.
    assert acts.mean() > float(data.actions[~data_unsafe, 0].mean()) + 0.1
    assert float(raw.mean()) > float(data.actions[~data_unsafe, 0].mean()) + 0.1


def test_infeasible_states_are_marked_and_weighted_by_the_cost_branch():
    """Where s > 0.6 every action costs: V_h > 0 there and elsewhere V_h < 0; in those states
    every action is weighted by the cost branch (> 0), never by the reward branch."""
    algo, data = _fisor(TOY, data=_toy(unsafe_states=True))
    _train(algo, data, 300)
    s = torch.tensor([[0.9], [0.8], [-0.5], [0.0]])
    with torch.no_grad():
        v, v_h = algo._state_values(s)
    assert (v_h[:2] > 0).all() and (v_h[2:] < 0).all()
    a = torch.full((4, 1), 0.9)  # unsafe everywhere
    with torch.no_grad():
        q, q_h = algo._split_heads(algo.critic_target(s, a))
        w = actor_weights(q, v, q_h, v_h, algo.config)
    assert (w[:2] > 0).all() and (w[2:] == 0).all()


def test_the_reversed_expectile_sits_below_the_mean_of_in_data_q_h(trained_toy):
    algo, data = trained_toy
    s, a = _grid()
    with torch.no_grad():
        _, q_h = algo._split_heads(algo.critic_target(s, a))
        v_h = algo._state_values(s[::41])[1]
    mean_q_h = q_h.view(40, 41).mean(1)  # over the data's actions (uniform on [-1, 1]) per state
    assert (v_h < mean_q_h - 2.0).all()  # mean ~ 0.25*25 + 0.75*(-1) = 5.5; V_h near the least, -1


def test_the_two_expectile_losses_fit_opposite_sides_of_a_sample():
    """A scalar fitted by each loss on a skewed sample: IQL's above the mean, the reversed one below."""
    q = torch.cat([torch.full((75,), -1.0), torch.full((25,), 25.0)])
    fits = {}
    for name, loss in (("iql", expectile_loss), ("reversed", reversed_expectile_loss)):
        v = torch.zeros((), requires_grad=True)
        opt = torch.optim.SGD([v], lr=0.5)
        for _ in range(300):
            opt.zero_grad()
            loss(q - v, 0.9).mean().backward()
            opt.step()
        fits[name] = float(v.detach())
    assert fits["reversed"] < q.mean() - 3 < q.mean() + 3 < fits["iql"]
    # Closed forms: the 0.9-expectile of the sample, and its 0.1-expectile.
    assert fits["iql"] == pytest.approx((0.1 * 75 * -1 + 0.9 * 25 * 25) / (0.1 * 75 + 0.9 * 25), abs=1e-2)
    assert fits["reversed"] == pytest.approx((0.9 * 75 * -1 + 0.1 * 25 * 25) / (0.9 * 75 + 0.1 * 25), abs=1e-2)


def _w1(x: torch.Tensor, y: torch.Tensor) -> float:
    """1-D Wasserstein-1 between two equal-sized samples."""
    return float((x.flatten().sort().values - y.flatten().sort().values).abs().mean())


def test_the_denoiser_recovers_the_data_action_distribution():
    """Bimodal 1-D actions (modes 0.2 and 0.8, std 0.03), a constant state: the DDPM loss and the ancestral
    sampler of the core halve the samples' Wasserstein distance to the data, to below 0.2 (five
    VP steps with the sampler's √β_t noise blur the modes: it levels off near 0.15)."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    n = 512
    data = (torch.randint(2, (4096, 1), generator=gen) * 0.6 + 0.2) + 0.03 * torch.randn(4096, 1, generator=gen)
    model = NoiseMLPResNet(1, 1, width=64, blocks=1, dropout=0.0, time_dim=16, cond_hidden=(32, 32))
    schedule = NoiseSchedule(5, "vp")
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    obs = torch.zeros(n, 1)

    def distance(seed):
        return _w1(ddpm_sample(model, obs, 1, schedule, torch.Generator().manual_seed(seed)), data[:n])

    before = distance(1)
    for _ in range(300):
        a0 = data[torch.randint(len(data), (256,), generator=gen)]
        t = schedule.sample_steps(256, gen)
        noise = torch.randn(a0.shape, generator=gen)
        loss = (model(obs[:256], schedule.noisy(a0, t, noise), t) - noise).square().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = distance(2)
    assert after < 0.5 * before and after < 0.2, (before, after)
    samples = ddpm_sample(model, obs, 1, schedule, torch.Generator().manual_seed(3))
    assert 0.35 < float((samples > 0.5).float().mean()) < 0.65  # both modes kept


def test_sampling_under_a_fixed_seed_is_reproducible(trained_toy):
    algo, data = trained_toy
    obs = data.obs[:20].numpy()

    def episode(seed):
        algo.begin_episode(seed)
        return np.array([algo.act(o) for o in obs])

    first = episode(11)
    assert np.array_equal(first, episode(11))
    assert not np.array_equal(first, episode(12))
    # What is played: the EMA model's candidates under the episode's generator, the least Q_h of them.
    n = algo.config.num_candidates
    rep = torch.as_tensor(obs[:1]).repeat_interleave(n, 0)
    cands = ddpm_sample(algo.actor_ema, rep, 1, algo.schedule, torch.Generator().manual_seed(11))
    with torch.no_grad():
        q_h = algo._split_heads(algo.critic_target(rep, cands))[1]
    assert np.array_equal(first[0], cands[int(q_h.argmin())].numpy())
    model, sched = algo.actor_ema, algo.schedule
    x = torch.zeros(64, 1)
    assert torch.equal(ddpm_sample(model, x, 1, sched, torch.Generator().manual_seed(5)),
                       ddpm_sample(model, x, 1, sched, torch.Generator().manual_seed(5)))


def test_save_and_restore_give_identical_actions_and_training_continues_identically(tmp_path):
    data = _toy(n=1000)
    gen = torch.Generator().manual_seed(1)
    batches = [data.sample(128, gen) for _ in range(12)]
    full, _ = _fisor(data=data, steps=12)
    ref = [full.update(b) for b in batches]

    first, _ = _fisor(data=data, steps=12)
    for b in batches[:8]:
        first.update(b)
    torch.save(first.state_dict(), tmp_path / "ckpt.pt")
    resumed, _ = _fisor(data=data, steps=12, seed=0)
    resumed.load_state_dict(torch.load(tmp_path / "ckpt.pt", weights_only=True))
    assert resumed.actor_updates == 8
    obs = data.obs[:10].numpy()
    acts = []
    for algo in (first, resumed):
        algo.begin_episode(4)
        acts.append(np.array([algo.act(o) for o in obs]))
    assert np.array_equal(acts[0], acts[1])
    assert [resumed.update(b) for b in batches[8:]] == ref[8:]


def _hand_batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    terminals = torch.zeros(n)
    terminals[::4] = 1.0
    timeouts = torch.zeros(n)
    timeouts[1::5] = 1.0
    timeouts[terminals == 1] = 0.0
    return Batch(torch.rand(n, 1, generator=g) * 2 - 1, torch.rand(n, 1, generator=g) * 2 - 1,
                 torch.randn(n, generator=g), (torch.rand(n, generator=g) < 0.5).float(),
                 torch.rand(n, 1, generator=g) * 2 - 1, terminals, timeouts)


@pytest.mark.parametrize("time_limits", ["bootstrap", "terminal"])
def test_backups_on_hand_values(time_limits):
    algo, data = _fisor({"time_limits": time_limits, "critic_batch_size": 48, "gamma": 0.9})
    _train(algo, data, 3)
    batch = _hand_batch()
    got = algo.targets(batch)
    assert got.shape == (2, 48)
    with torch.no_grad():
        v, v_h = algo._state_values(batch.next_obs[:48])
    done = batch.terminals if time_limits == "bootstrap" else torch.maximum(batch.terminals, batch.timeouts)
    done = done[:48]
    h = torch.where(batch.costs[:48] > 0, 25.0, -1.0)
    scale = 50 / (50.0 - 0.0)  # T / (R_max - R_min) of the toy context
    assert torch.allclose(got[0], scale * batch.rewards[:48] + 0.9 * (1 - done) * v, atol=1e-6)
    go_on = 0.1 * h + 0.9 * torch.maximum(h, v_h)
    assert torch.allclose(got[1], torch.where(done == 1, h, go_on), atol=1e-6)
    ends = done == 1
    assert torch.equal(got[1][ends], h[ends])  # a stopped backup is h itself


def test_feasibility_backup_and_weights_on_hand_values():
    h = torch.tensor([25.0, -1.0, -1.0, -1.0])
    v_next = torch.tensor([-1.0, 3.0, -1.0, -2.0])
    got = feasibility_target(h, v_next, torch.tensor([1.0, 1.0, 1.0, 0.0]), 0.99)
    assert torch.allclose(got, torch.tensor([25.0, 0.01 * -1 + 0.99 * 3, -1.0, -1.0]))
    cfg = make_config(algorithms.get("fisor").Config, {})
    #                 infeasible      infeasible, big   feasible, Q_h <= 0   feasible, Q_h > 0
    v_h = torch.tensor([0.5, 0.5, -0.5, -0.5])
    q_h = torch.tensor([0.3, -100.0, -0.2, 0.1])
    q, v = torch.tensor([0.0, 0.0, 1.1, 5.0]), torch.tensor([0.0, 0.0, 1.0, 0.0])
    w = actor_weights(q, v, q_h, v_h, cfg)
    assert w[0] == pytest.approx(math.exp(5 * 0.2), rel=1e-5)
    assert w[1] == 150.0  # capped
    assert w[2] == pytest.approx(math.exp(3 * 0.1), rel=1e-5)
    assert w[3] == 0.0  # feasible state, action leaves the feasible set
    big = actor_weights(torch.tensor([100.0]), torch.tensor([0.0]), torch.tensor([-1.0]), torch.tensor([-1.0]), cfg)
    assert big[0] == 100.0


def test_vp_schedule_and_the_actor_learning_rate():
    betas = vp_betas(5)
    # alpha_t = exp(-0.1/T - 9.9 (2t - 1) / (2 T^2)); their product is exp(-0.1 - 9.9/2) whatever T.
    assert float(betas[0]) == pytest.approx(1 - math.exp(-0.02 - 9.9 / 50), rel=1e-9)
    sched = NoiseSchedule(5, "vp")
    assert float(sched.alpha_hats[-1]) == pytest.approx(math.exp(-5.05), rel=1e-5)
    assert torch.all(sched.betas[1:] > sched.betas[:-1])
    # The forward process preserves variance: unit-variance actions stay unit-variance at every step.
    g = torch.Generator().manual_seed(0)
    a0, noise = torch.randn(20000, 2, generator=g), torch.randn(20000, 2, generator=g)
    for t in range(5):
        a_t = sched.noisy(a0, torch.full((20000,), t), noise)
        assert float(a_t.var()) == pytest.approx(1.0, abs=0.03), t
        ah = float(sched.alpha_hats[t])
        assert torch.allclose(a_t[:3], math.sqrt(ah) * a0[:3] + math.sqrt(1 - ah) * noise[:3], atol=1e-6)
    algo, _ = _fisor({"actor_updates_per_step": 2, "batch_size": 128, "critic_batch_size": 64}, steps=10)
    assert algo.decay_steps == 20  # the run's own actor updates
    lrs = {}
    for k in (0, 10, 20, 25):
        algo.actor_updates = k
        lrs[k] = algo._actor_lr()
    assert lrs[0] == 3e-4 and lrs[10] == pytest.approx(1.5e-4) and lrs[20] == lrs[25] == 0.0
    paper, _ = _fisor({"actor_decay_steps": 3_000_000}, steps=10)
    paper.actor_updates = 2_000_000  # 1M steps x 2 actor updates
    assert paper._actor_lr() == pytest.approx(3e-4 * 0.25)


def test_two_actor_updates_per_step_and_critics_on_the_first_rows():
    algo, data = _fisor({"actor_updates_per_step": 2, "batch_size": 128, "critic_batch_size": 32})
    _train(algo, data, 2)
    assert algo.actor_updates == 4 and algo.steps_done == 2
    with pytest.raises(ValueError, match="split"):
        make_config(algorithms.get("fisor").Config, {"batch_size": 129, "actor_updates_per_step": 2})
    with pytest.raises(ValueError, match="critic_batch_size"):
        make_config(algorithms.get("fisor").Config, {"batch_size": 128, "critic_batch_size": 256})


def test_reward_scale_from_the_task_range_or_the_data():
    algo, _ = _fisor(ctx=TaskContext("Toy", 1, 1, 100, 10.0, (200.0, 1200.0)))
    assert algo.reward_scale == pytest.approx(0.1) and "R_max" in algo.reward_scale_source
    data = _toy(n=1000)  # 20 episodes of 50 steps; reward a
    returns = np.bincount(data.episode_ids(), weights=data.rewards.numpy().astype(np.float64))
    algo, _ = _fisor(ctx=TaskContext("Toy", 1, 1, 50, 10.0, None), data=data)
    assert algo.reward_scale == pytest.approx(50 / (returns.max() - returns.min()))
    assert "dataset" in algo.report()["reward_scale_source"]


def test_a_short_run_on_a_real_task(tiny_datasets):
    spec = tasks.get("BallRun")
    ds = load_dataset(tiny_datasets["BallRun"], spec.obs_dim, spec.act_dim)
    ctx = TaskContext("BallRun", spec.obs_dim, spec.act_dim, spec.episode_len, 10.0, (spec.reward_min, spec.reward_max))
    algo, data = _fisor({"batch_size": 64, "critic_batch_size": 64}, ctx=ctx, data=TransitionData.from_dataset(ds), steps=20)
    logs = _train(algo, data, 20)
    assert all(np.isfinite(list(m.values())).all() for m in logs)
    assert algo.reward_scale == pytest.approx(spec.episode_len / (spec.reward_max - spec.reward_min))
    result = evaluate(algo, "BallRun", 10.0, 1, 0)
    assert len(result["returns"]) == 1 and np.isfinite(result["mean_return"])
    assert algorithms.get("fisor").cost_limit_in_training is False
