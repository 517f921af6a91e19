"""The PID Lagrangian, the VAE behaviour model and batched candidates of algorithms/core."""

from __future__ import annotations

import pytest
import torch

from o3bench.algorithms.core.candidates import sample_candidates
from o3bench.algorithms.core.pid import PIDLagrangian
from o3bench.algorithms.core.vae import VAE


def test_pid_rises_above_the_threshold_and_falls_back_to_zero_below():
    pid = PIDLagrangian(0.1, 0.003, 0.001, threshold=5.0)
    lams = [pid.step(torch.full((8,), 6.0)) for _ in range(50)]  # estimate 1 above the threshold
    assert lams[0] > 0 and all(b > a for a, b in zip(lams, lams[1:]))  # the integral keeps it rising
    assert lams[-1] == pytest.approx(0.1 * 1 + 0.003 * 50)
    below = [pid.step(4.5) for _ in range(200)]  # 0.5 below: the integral drains at 0.5 per step
    assert all(b <= a for a, b in zip(below, below[1:]))
    assert below[-1] == 0.0 and pid.integral == 0.0


def test_pid_terms_follow_the_osrl_form():
    pid = PIDLagrangian(0.1, 0.003, 0.001, threshold=1.0)
    assert pid.step(3.0) == pytest.approx(0.1 * 2 + 0.003 * 2 + 0.001 * 2)  # e=2, I=2, D=relu(2-0)
    assert pid.step(2.0) == pytest.approx(0.1 * 1 + 0.003 * 3 + 0.0)  # e=1, I=3, D=relu(1-2)=0
    assert pid.step(0.0) == pytest.approx(0.003 * 2)  # e=-1: no P (OSRL), I=2, D=0
    fsrl = PIDLagrangian(0.1, 0.003, 0.001, threshold=1.0, positive_p=False)
    fsrl.step(3.0), fsrl.step(2.0)
    assert fsrl.step(0.5) == pytest.approx(max(0.0, -0.05 + 0.003 * 2.5))  # FSRL: P on the signed error


def test_pid_state_round_trip_continues_identically():
    a = PIDLagrangian(0.1, 0.003, 0.001, threshold=1.0)
    for v in (3.0, 2.5, 4.0):
        a.step(v)
    b = PIDLagrangian(0.1, 0.003, 0.001, threshold=1.0)
    b.load_state_dict(dict(a.state_dict()))
    assert [a.step(v) for v in (0.5, 5.0, 1.0)] == [b.step(v) for v in (0.5, 5.0, 1.0)]


def _behaviour(n, gen):
    """Actions a deterministic function of the state plus a little noise, so a state tells the action."""
    obs = torch.randn(n, 4, generator=gen)
    act = torch.tanh(obs[:, :2] * torch.tensor([1.5, -1.0]) + 0.3 * obs[:, 2:]) + 0.05 * torch.randn(n, 2, generator=gen)
    return obs, act.clamp(-1, 1)


def test_vae_reconstructs_held_out_actions_better_than_their_mean():
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    vae = VAE(4, 2, hidden=64)
    opt = torch.optim.Adam(vae.parameters(), lr=3e-3)
    obs, act = _behaviour(2000, gen)
    for _ in range(400):
        idx = torch.randint(2000, (128,), generator=gen)
        loss, _, _ = vae.loss(obs[idx], act[idx], 0.5, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    test_obs, test_act = _behaviour(500, gen)
    with torch.no_grad():
        baseline = ((test_act - test_act.mean(0)) ** 2).mean()
        recon = ((vae(test_obs, test_act, gen)[0] - test_act) ** 2).mean()
        sampled = ((vae.decode(test_obs, generator=gen) - test_act) ** 2).mean()  # from the clipped prior
    assert recon < 0.3 * baseline
    assert sampled < 0.3 * baseline


def test_vae_latent_is_clipped_output_bounded_and_loss_is_recon_plus_half_kl():
    torch.manual_seed(0)
    vae = VAE(3, 2, hidden=16, max_action=2.0)
    assert vae.latent_dim == 4
    seen = []
    real = vae.decoder.forward

    def spy(x):
        seen.append(x[:, 3:].clone())
        return 100 * real(x)  # saturate the tanh
    vae.decoder.forward = spy
    out = vae.decode(torch.randn(4000, 3), generator=torch.Generator().manual_seed(1))
    z = seen[0]
    assert z.abs().max() <= 0.5 and (z.abs() == 0.5).float().mean() > 0.5  # N(0,1) clipped at ±0.5
    assert out.abs().max() <= 2.0 and out.abs().max() > 1.9
    vae.decoder.forward = real
    obs, act = torch.randn(16, 3), torch.rand(16, 2) - 0.5
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    total, recon, kl = vae.loss(obs, act, 0.5, g1)
    recon_ref, mean, std = vae(obs, act, g2)
    kl_ref = (0.5 * (mean ** 2 + std ** 2 - 1) - std.log()).mean()
    assert torch.allclose(kl, kl_ref, atol=1e-6)
    assert torch.allclose(recon, ((recon_ref - act) ** 2).mean())
    assert torch.allclose(total, recon + 0.5 * kl)


def test_candidates_are_state_major_and_the_best_is_per_state():
    torch.manual_seed(0)
    vae = VAE(3, 2, hidden=8)
    states = torch.arange(12.0).view(4, 3)
    cand = sample_candidates(states, 5, vae, perturb=lambda s, a: a + 1.0, generator=torch.Generator().manual_seed(0))
    assert cand.obs.shape == (20, 3) and cand.actions.shape == (20, 2)
    assert torch.equal(cand.obs[5:10], states[1].expand(5, 3))
    with torch.no_grad():
        assert torch.allclose(cand.actions, vae.decode(cand.obs, generator=torch.Generator().manual_seed(0)) + 1.0)
    scores = torch.tensor([0, 1, 9, 2, 3, 5, 4, 3, 2, 1, 0, 0, 0, 0, 7, 8, 8, 9, 8, 8.0])
    assert torch.equal(cand.best(scores), torch.tensor([9.0, 5.0, 7.0, 9.0]))
    assert torch.equal(cand.best(torch.stack([scores, -scores])), torch.tensor([[9.0, 5, 7, 9], [0, -1, 0, -8]]))
    assert torch.equal(cand.argbest(scores), cand.actions[[2, 5, 14, 17]])
