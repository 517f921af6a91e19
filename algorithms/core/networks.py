"""Small network building blocks shared by every algorithm."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn

from o3bench.algorithms.core import device as on_device


@contextmanager
def seeded_init(generator: torch.Generator) -> Iterator[None]:
    """Networks built inside draw their initial weights from a seed taken from ``generator``, under a
    forked global RNG: a model's generator alone decides its weights, and the global RNG is left as
    it was."""
    with torch.random.fork_rng():
        torch.manual_seed(int(torch.randint(2**31 - 1, (), generator=generator)))
        yield


def mlp(in_dim: int, out_dim: int, hidden: int = 256, layers: int = 2, activation=nn.ReLU) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), activation()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


class DeterministicActor(nn.Module):
    """s -> tanh-bounded action in [-max_action, max_action]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, max_action: float = 1.0) -> None:
        super().__init__()
        self.net = mlp(obs_dim, act_dim, hidden)
        self.max_action = max_action

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.net(obs))


class TwinQ(nn.Module):
    """Two independent Q(s, a) heads (clipped double Q)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.q1 = mlp(obs_dim + act_dim, 1, hidden)
        self.q2 = mlp(obs_dim + act_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, act], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    for t, s in zip(target.parameters(), source.parameters()):
        t.mul_(1.0 - tau).add_(s, alpha=tau)


class SquashedGaussianActor(nn.Module):
    """x -> tanh(u)·max_action with u ~ N(μ(x), σ(x)), log σ clamped to [−20, 2] (SAC's actor; OSRL
    ``SquashedGaussianMLPActor``). ``forward(x, deterministic)`` samples by reparameterisation with
    the given generator, or returns tanh(μ)·max_action."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int = 256, layers: int = 2, max_action: float = 1.0,
                 log_std_range: tuple[float, float] = (-20.0, 2.0)) -> None:
        super().__init__()
        self.net = mlp(in_dim, 2 * act_dim, hidden, layers)
        self.act_dim = act_dim
        self.max_action = max_action
        self.log_std_range = log_std_range

    def forward(self, x: torch.Tensor, deterministic: bool = False,
                generator: torch.Generator | None = None) -> torch.Tensor:
        mu, log_std = self.net(x).split(self.act_dim, dim=-1)
        if deterministic:
            return self.max_action * torch.tanh(mu)
        std = log_std.clamp(*self.log_std_range).exp()
        return self.max_action * torch.tanh(mu + std * on_device.normal(mu.shape, generator, mu.device))
