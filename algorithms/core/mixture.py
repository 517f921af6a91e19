"""A uniform mixture of stored policies, one member per episode (the output of Le et al. 2019, and
O3SRL's ``uniform_mixture``): the member is drawn from the episode's seed alone, so an episode plays
the same member whether it runs alone or in a batch, and whatever ran before it."""

from __future__ import annotations

import copy
from typing import Sequence

import numpy as np
import torch


def member_for_episode(episode_seed: int, members: int) -> int:
    """The member index an episode plays: a draw from a generator seeded by the episode's seed."""
    return int(np.random.default_rng(episode_seed).integers(members))


class PolicyMixture:
    """Members given as actor state dicts, played through copies of ``template``; with no member
    stored yet, the template actor itself."""

    def __init__(self, template: torch.nn.Module, members: Sequence[dict[str, torch.Tensor]]) -> None:
        self.template, self.members = template, list(members)
        self._nets: dict[int, torch.nn.Module] = {}

    def __len__(self) -> int:
        return len(self.members)

    def member_for(self, episode_seed: int) -> int:
        return member_for_episode(episode_seed, len(self.members)) if self.members else 0

    def net(self, member: int) -> torch.nn.Module:
        if not self.members:
            return self.template
        if member not in self._nets:  # built once per member and kept
            self._nets[member] = copy.deepcopy(self.template)
            self._nets[member].load_state_dict(self.members[member])
        return self._nets[member]

    @torch.no_grad()
    def act(self, x: torch.Tensor, row_members: Sequence[int]) -> torch.Tensor:
        """Actions for the (normalised) states ``x``, row i played by member ``row_members[i]``:
        one forward per member present."""
        row_member = np.asarray(row_members)
        out = None
        for m in np.unique(row_member):
            sel = torch.as_tensor(np.flatnonzero(row_member == m), device=x.device)
            y = self.net(int(m))(x[sel])
            if out is None:
                out = torch.empty(len(x), y.shape[-1], device=x.device)
            out[sel] = y
        return out
