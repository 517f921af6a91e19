"""The batched critic ensemble: equal to N separate MLPs, its reductions, its fused target update."""

from __future__ import annotations

import pytest
import torch

from o3bench.algorithms.core.ensemble import CriticEnsemble, TwinCritic, reduce_heads, soft_update_
from o3bench.algorithms.core.networks import TwinQ, mlp


def _mlps(n, obs_dim, act_dim, hidden, seed=0):
    torch.manual_seed(seed)
    return [mlp(obs_dim + act_dim, 1, hidden) for _ in range(n)]


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_ensemble_equals_separate_mlps_forward_and_gradients(n):
    obs_dim, act_dim, hidden = 7, 3, 64
    nets = _mlps(n, obs_dim, act_dim, hidden)
    ens = CriticEnsemble(obs_dim, act_dim, n, hidden).load_from_mlps(nets)
    gen = torch.Generator().manual_seed(1)
    obs, act = torch.randn(33, obs_dim, generator=gen), torch.randn(33, act_dim, generator=gen)
    x = torch.cat([obs, act], -1)
    ref = torch.stack([net(x).squeeze(-1) for net in nets])
    out = ens(obs, act)
    assert out.shape == (n, 33)
    assert (out - ref).abs().max() <= 1e-6
    # Gradients of a loss summed over heads: each head's equals its own MLP's.
    target = torch.randn(n, 33, generator=gen)
    ((ref - target) ** 2).mean(1).sum().backward()
    ((out - target) ** 2).mean(1).sum().backward()
    for h, net in enumerate(nets):
        linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        for src, dst in zip(linears, ens.linear_layers()):
            assert (dst.weight.grad[h] - src.weight.grad.T).abs().max() <= 1e-6
            assert (dst.bias.grad[h, 0] - src.bias.grad).abs().max() <= 1e-6


def test_repeated_states_forward_equals_the_plain_forward():
    ens = CriticEnsemble(5, 2, 4, 32)
    gen = torch.Generator().manual_seed(2)
    states, actions = torch.randn(6, 5, generator=gen), torch.randn(6 * 3, 2, generator=gen)
    plain = ens(states.repeat_interleave(3, 0), actions)
    assert (ens.forward_repeated(states, actions, 3) - plain).abs().max() <= 1e-6


def test_twin_critic_is_a_drop_in_for_twinq():
    twin = TwinQ(6, 2, 32)
    ens = TwinCritic(6, 2, 32).load_from_mlps([twin.q1, twin.q2])
    obs, act = torch.randn(10, 6), torch.randn(10, 2)
    (a1, a2), (b1, b2) = twin(obs, act), ens(obs, act)
    assert b1.shape == a1.shape == (10,)
    assert (a1 - b1).abs().max() <= 1e-6 and (a2 - b2).abs().max() <= 1e-6
    assert torch.equal(ens.heads(obs, act), torch.stack([b1, b2]))


def test_heads_train_like_separate_networks_under_one_adam():
    """Heads share nothing: one Adam over the stacked weights is N Adams over N MLPs."""
    nets = _mlps(3, 4, 2, 16)
    ens = CriticEnsemble(4, 2, 3, 16).load_from_mlps(nets)
    opt_e = torch.optim.Adam(ens.parameters(), lr=1e-2, fused=True)
    opts = [torch.optim.Adam(n.parameters(), lr=1e-2) for n in nets]
    gen = torch.Generator().manual_seed(3)
    for _ in range(5):
        obs, act, y = torch.randn(20, 4, generator=gen), torch.randn(20, 2, generator=gen), torch.randn(20, generator=gen)
        x = torch.cat([obs, act], -1)
        for net, opt in zip(nets, opts):
            opt.zero_grad()
            ((net(x).squeeze(-1) - y) ** 2).mean().backward()
            opt.step()
        opt_e.zero_grad()
        ((ens(obs, act) - y) ** 2).mean(1).sum().backward()
        opt_e.step()
    ref = torch.stack([net(x).squeeze(-1) for net in nets])
    assert (ens(obs, act) - ref).abs().max() <= 1e-5


def test_reductions():
    q = torch.tensor([[1.0, 5.0], [3.0, -1.0], [2.0, 0.0], [4.0, 2.0]])  # 4 heads, 2 samples
    assert torch.equal(reduce_heads(q, "min"), torch.tensor([1.0, -1.0]))
    assert torch.equal(reduce_heads(q, "max"), torch.tensor([4.0, 5.0]))
    assert torch.allclose(reduce_heads(q, "mean"), torch.tensor([2.5, 1.5]))
    assert torch.allclose(reduce_heads(q, "mix", lam=0.75), torch.tensor([0.75 * 1 + 0.25 * 4, 0.75 * -1 + 0.25 * 5]))
    # Upper quantile with linear interpolation: 0.75 of sorted [1, 2, 3, 4] lies at 3.25.
    assert torch.allclose(reduce_heads(q, "quantile", quantile=0.75)[0], torch.tensor(3.25))
    with pytest.raises(ValueError, match="not one of"):
        reduce_heads(q, "median")


def test_fused_soft_update_is_polyak_over_every_module():
    a, b = CriticEnsemble(3, 1, 2, 8), CriticEnsemble(3, 1, 2, 8)
    ta, tb = a.make_target(), b.make_target()
    with torch.no_grad():
        for p in list(a.parameters()) + list(b.parameters()):
            p.add_(1.0)
    before = [p.clone() for p in list(ta.parameters()) + list(tb.parameters())]
    soft_update_([ta, tb], [a, b], 0.1)
    for old, new, src in zip(before, list(ta.parameters()) + list(tb.parameters()), list(a.parameters()) + list(b.parameters())):
        assert torch.allclose(new, 0.9 * old + 0.1 * src, atol=1e-7)
    assert not any(p.requires_grad for p in ta.parameters())
