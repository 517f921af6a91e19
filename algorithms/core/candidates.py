"""Batched candidate actions: n actions per state drawn, perturbed and scored as one batch.

BCQ-style methods evaluate a set of sampled actions at every next state (BCQ-Lag: 10 per state,
BEAR's MMD samples, CCAC's and FISOR's sampled action sets). Done per state or per sample this is
a Python loop of tiny forwards; here the B states are repeated n times (``repeat_interleave``, so
the n candidates of a state are adjacent), pushed through the behaviour model, the perturbation
and the critics once as a (B·n) batch, and the scores folded back to (…, B, n).

A candidate batch can be scored by several critics (reward and cost heads in one ensemble), so
one draw serves every target that needs it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from o3bench.algorithms.core.vae import VAE


@dataclass
class Candidates:
    """n candidate actions for each of B states, flattened state-major: row b·n + j is (s_b, a_bj)."""

    states: torch.Tensor   # (B, obs_dim), each state once
    obs: torch.Tensor      # (B·n, obs_dim), each state repeated n times
    actions: torch.Tensor  # (B·n, act_dim)
    n: int

    def fold(self, scores: torch.Tensor) -> torch.Tensor:
        """(…, B·n) scores -> (…, B, n)."""
        return scores.unflatten(-1, (-1, self.n))

    def best(self, scores: torch.Tensor) -> torch.Tensor:
        """The highest score per state: (…, B·n) -> (…, B)."""
        return self.fold(scores).amax(-1)

    def argbest(self, scores: torch.Tensor) -> torch.Tensor:
        """The action with the highest score per state, (B, act_dim), for a (B·n) score vector."""
        idx = self.fold(scores).argmax(-1)
        acts = self.actions.unflatten(0, (-1, self.n))
        return acts[torch.arange(acts.shape[0], device=acts.device), idx]


def sample_candidates(obs: torch.Tensor, n: int, vae: VAE,
                      perturb: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                      generator: torch.Generator | None = None) -> Candidates:
    """Draw n behaviour-model actions per state (clipped latent) and apply ``perturb`` (s, a) -> a'."""
    rep = obs.repeat_interleave(n, dim=0)
    actions = vae.decode(rep, generator=generator)
    if perturb is not None:
        actions = perturb(rep, actions)
    return Candidates(obs, rep, actions, n)
