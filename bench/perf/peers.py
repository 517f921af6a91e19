"""``o3bench perf --sections peers``: o3bench's single-critic TD3+BC against d3rlpy's ``TD3PlusBC``,
and three seeds of it trained as one stacked ensemble against three separate learners, side by
side in one run (the same alternating blocks as the updates section).

- ``td3bc``: ``algorithms.o3srl.oracles.TD3BCOracle`` with one twin critic (the reward): the update
  O3SRL's oracle makes with ``critic_mode = single``, TD3+BC's defaults.
- ``d3rlpy_td3bc``: d3rlpy's ``TD3PlusBCConfig`` (batch 256, its default 2 x 256 encoders, lr 3e-4,
  tau 0.005, smoothing 0.2 clipped at 0.5, alpha 2.5, actor every 2 steps) built for the same
  shapes; a step is its impl's ``update`` on a ``TorchMiniBatch`` made of the same tensors, so the
  conversion from numpy that its public ``update`` adds is not charged to it. d3rlpy 2.8.1 pins
  gymnasium 1.0.0 and gym, so it does not install beside o3bench's stack; put it in a folder of its
  own and name it (``--d3rlpy-site DIR`` or ``$D3RLPY_SITE``)::

      pip install --target DIR --no-deps d3rlpy==2.8.1 gym==0.26.2 gym-notices structlog colorama \\
          dataclasses-json marshmallow typing-inspect mypy-extensions click scikit-learn threadpoolctl joblib

  Without it the section says d3rlpy was not found and times the rest.
- ``stacked_td3bc_x3``: ``StackedTD3BC``, three seeds' actors and twin critics as stacked weights
  (``core.ensemble.EnsembleLinear``: one ``baddbmm`` per layer for all seeds), each seed on its own
  batch; against ``td3bc`` stepped once per seed, so the ratio is stacked throughput over separate
  throughput for the same three trainings.
"""

from __future__ import annotations

import os
import sys

import torch
from torch import nn

from o3bench.algorithms.core.ensemble import CriticEnsemble, EnsembleLinear, frozen_copy, set_requires_grad, soft_update_
from o3bench.algorithms.core.sampling import Batch, TransitionData

TD3BC = {"lr": 3e-4, "gamma": 0.99, "tau": 0.005, "policy_noise": 0.2, "noise_clip": 0.5, "policy_freq": 2,
         "alpha": 2.5, "hidden": 256}


# ---------------------------------------------------------------- o3bench's single-critic TD3+BC
def td3bc_step(obs_dim: int, act_dim: int, seed: int = 0):
    """One o3bench TD3+BC learner (one twin critic) and its step on a batch."""
    from o3bench.algorithms.o3srl.oracles import TD3BCOracle

    oracle = TD3BCOracle(obs_dim, act_dim, ["reward"], torch.Generator().manual_seed(seed), time_limits="terminal")

    def step(batch: Batch) -> object:
        return oracle.update(batch, {"reward": batch.rewards}, {"reward": 1.0})
    return step


def separate_steps(obs_dim: int, act_dim: int, seeds: int):
    """``seeds`` separate o3bench TD3+BC learners; a step steps each on its own batch."""
    steps = [td3bc_step(obs_dim, act_dim, s) for s in range(seeds)]

    def step(batches: list[Batch]) -> object:
        return [f(b) for f, b in zip(steps, batches)]
    return step


# ---------------------------------------------------------------- d3rlpy
def load_d3rlpy(site: str | None = None):
    """The d3rlpy module (from ``site``, ``$D3RLPY_SITE`` or the environment), or None."""
    site = site or os.environ.get("D3RLPY_SITE")
    if site and site not in sys.path:
        sys.path.append(site)  # after the venv: o3bench's torch and gymnasium stay the ones imported
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import d3rlpy
    except ImportError:
        return None
    return d3rlpy


def d3rlpy_step(d3rlpy, obs_dim: int, act_dim: int, seed: int = 0):
    """d3rlpy's TD3PlusBC at TD3+BC's defaults for these shapes, stepped through its impl."""
    from d3rlpy.torch_utility import TorchMiniBatch

    d3rlpy.seed(seed)
    algo = d3rlpy.algos.TD3PlusBCConfig(batch_size=256).create(device="cpu:0")
    algo.create_impl((obs_dim,), act_dim)
    counter = {"step": 0}

    def step(batch: Batch) -> object:
        n = len(batch.obs)
        tb = TorchMiniBatch(observations=batch.obs, actions=batch.actions, rewards=batch.rewards.unsqueeze(1),
                            next_observations=batch.next_obs, next_actions=batch.actions,
                            returns_to_go=torch.zeros(n, 1), terminals=batch.terminals.unsqueeze(1),
                            intervals=torch.ones(n, 1), device="cpu:0", numpy_batch=None)
        out = algo.impl.update(tb, counter["step"])
        counter["step"] += 1
        return out
    return step


# ---------------------------------------------------------------- stacked seeds
class StackedActor(nn.Module):
    """n deterministic tanh actors (2 hidden layers) as stacked weights: (n, B, obs) -> (n, B, act)."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.layers = nn.ModuleList([EnsembleLinear(n, obs_dim, hidden), EnsembleLinear(n, hidden, hidden),
                                     EnsembleLinear(n, hidden, act_dim)])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return torch.tanh(self.layers[-1](x))


class StackedTD3BC:
    """TD3+BC (Fujimoto & Gu 2021, one twin critic) for ``n`` seeds at once, each on its own batch.

    Seeds share no parameter: seed i's actor is slice i of every actor layer, its twin critic heads
    2i and 2i + 1 of one ``CriticEnsemble``; the losses are summed over seeds, so each seed's
    gradient is the one it would get alone, and one Adam over the stacked tensors is n Adams (Adam
    is elementwise). lambda_bc = alpha / mean|Q1| is taken per seed over its own batch."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, seed: int = 0) -> None:
        gen = torch.Generator().manual_seed(seed)
        self.n, self.generator = n, gen
        with torch.random.fork_rng():
            torch.manual_seed(int(torch.randint(2**31, (1,), generator=gen)))
            self.actor = StackedActor(n, obs_dim, act_dim, TD3BC["hidden"])
            self.critics = CriticEnsemble(obs_dim, act_dim, 2 * n, TD3BC["hidden"])
        self.actor_target, self.critic_targets = frozen_copy(self.actor), frozen_copy(self.critics)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=TD3BC["lr"])
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=TD3BC["lr"])
        self.updates = 0

    def _q(self, critics: nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(n, B, obs), (n, B, act) -> (n, 2, B): each seed's twin heads on its own rows."""
        sa = torch.cat([obs, act], -1)
        sa = sa.unsqueeze(1).expand(-1, 2, -1, -1).reshape(2 * self.n, *sa.shape[1:])
        return critics._from_first(critics.hidden_layers[0](sa)).view(self.n, 2, -1)

    def update(self, batches: list[Batch]) -> dict[str, torch.Tensor]:
        obs = torch.stack([b.obs for b in batches])
        act = torch.stack([b.actions for b in batches])
        with torch.no_grad():
            next_obs = torch.stack([b.next_obs for b in batches])
            noise = (torch.randn(act.shape, generator=self.generator) * TD3BC["policy_noise"]).clamp(
                -TD3BC["noise_clip"], TD3BC["noise_clip"])
            next_act = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
            next_q = self._q(self.critic_targets, next_obs, next_act).amin(1)
            not_done = 1.0 - torch.stack([b.terminals for b in batches])
            y = torch.stack([b.rewards for b in batches]) + TD3BC["gamma"] * not_done * next_q
        critic_loss = (self._q(self.critics, obs, act) - y.unsqueeze(1)).pow(2).mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.detach()}
        self.updates += 1
        if self.updates % TD3BC["policy_freq"] == 0:
            pi = self.actor(obs)
            set_requires_grad(self.critics, False)
            q1 = self._q(self.critics, obs, pi)[:, 0]  # (n, B)
            set_requires_grad(self.critics, True)
            lmbda = TD3BC["alpha"] / q1.abs().mean(-1).detach().clamp_min(1e-6)  # per seed
            actor_loss = (-lmbda * q1.mean(-1) + (pi - act).pow(2).mean((-1, -2))).sum()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            soft_update_([self.actor_target, self.critic_targets], [self.actor, self.critics], TD3BC["tau"])
            out["actor_loss"] = actor_loss.detach()
        return out


def stacked_step(obs_dim: int, act_dim: int, seeds: int):
    learner = StackedTD3BC(seeds, obs_dim, act_dim)
    return learner.update


class SeedBatches:
    """Stands in for the data of an entry that steps several seeds: ``sample`` gives one batch per seed."""

    def __init__(self, data: TransitionData, seeds: int) -> None:
        self.data, self.seeds = data, seeds

    def sample(self, batch_size: int, gen: torch.Generator) -> list[Batch]:
        return [self.data.sample(batch_size, gen) for _ in range(self.seeds)]
