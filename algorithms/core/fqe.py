"""Fitted Q evaluation (FQE): the value of one fixed policy, learned from the dataset alone.

Le, Voloshin & Yue (ICML 2019, "Batch Policy Learning under Constraints", Algorithm 3) evaluate a
policy pi off-policy by regressing Q onto r + gamma Q_prev(s', pi(s')) over the dataset's
transitions, and read V^pi = E_{s0}[Q(s0, pi(s0))] at the initial states. Here the regression is
done by gradient steps (as the offline RL oracles train), with a soft-updated target network in
place of Le et al.'s "fit Q_k, then freeze it as Q_{k+1}'s target" (tau = 1 every fit); one head
per signal (a reward and a cost), all heads of one ``CriticEnsemble``, so one step evaluates both.

Time-limit truncations enter the backup as every other critic's do (``algorithms.core.budget``).
"""

from __future__ import annotations

from typing import Callable

import torch

from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import check_time_limits
from o3bench.algorithms.core.ensemble import CriticEnsemble, frozen_copy, soft_update_
from o3bench.algorithms.core.networks import seeded_init
from o3bench.algorithms.core.sampling import Batch

Policy = Callable[[torch.Tensor], torch.Tensor]  # raw (unnormalised) states -> actions, no gradient


class FittedQEvaluation:
    """Q^pi of a fixed policy for each named signal; ``value`` reads the mean over given states."""

    def __init__(self, obs_dim: int, act_dim: int, signals: list[str], generator: torch.Generator,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None, hidden: int = 256,
                 lr: float = 3e-4, gamma: float = 0.99, tau: float = 0.005, time_limits: str = "bootstrap") -> None:
        if not signals:
            raise ValueError("FQE needs at least one signal to evaluate")
        check_time_limits(time_limits)
        self.obs_dim, self.act_dim, self.hidden, self.lr = obs_dim, act_dim, hidden, lr
        self.signals = list(signals)
        self.generator, self.gamma, self.tau, self.time_limits = generator, gamma, tau, time_limits
        self.obs_mean = obs_mean if obs_mean is not None else torch.zeros(obs_dim)
        self.obs_std = obs_std if obs_std is not None else torch.ones(obs_dim)
        self.device = self.obs_mean.device  # where the heads live (``to``)
        self.updates = 0
        self.reinitialise()

    def to(self, device: torch.device | str) -> "FittedQEvaluation":
        """Heads and state statistics moved to ``device``; a later ``reinitialise`` builds there."""
        self.device = torch.device(device)
        self.obs_mean, self.obs_std = self.obs_mean.to(self.device), self.obs_std.to(self.device)
        on_device.move_modules(self.modules(), self.device)
        return self

    def reinitialise(self) -> None:
        """Fresh Q heads, target and optimiser (a cold start for a new policy), drawn from the generator."""
        with seeded_init(self.generator):
            self.q = CriticEnsemble(self.obs_dim, self.act_dim, len(self.signals), self.hidden)
        self.q_target = frozen_copy(self.q)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=self.lr)
        if self.device.type != "cpu":
            self.to(self.device)

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def update(self, batch: Batch, signals: dict[str, torch.Tensor], policy: Policy) -> torch.Tensor:
        """One regression step of every head onto signal + gamma * Q_target(s', pi(s')); returns the loss."""
        with torch.no_grad():
            next_act = policy(batch.next_obs)
            next_q = self.q_target(self.normalise(batch.next_obs), next_act)  # (heads, B)
            y = torch.stack([signals[n] for n in self.signals]) + self.gamma * batch.not_done(self.time_limits) * next_q
        q = self.q(self.normalise(batch.obs), batch.actions)
        loss = (q - y).pow(2).mean(-1).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        soft_update_([self.q_target], [self.q], self.tau)
        self.updates += 1
        return loss.detach()

    @torch.no_grad()
    def value(self, states: torch.Tensor, policy: Policy) -> dict[str, float]:
        """Mean over ``states`` (raw) of Q(s, pi(s)) per signal: V^pi where ``states`` are start states."""
        q = self.q(self.normalise(states), policy(states)).mean(-1)
        return {n: float(q[i]) for i, n in enumerate(self.signals)}

    def modules(self, prefix: str = "fqe") -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        return {f"{prefix}_q": self.q, f"{prefix}_q_target": self.q_target, f"{prefix}_opt": self.opt}
