"""Transition batches sampled uniformly with replacement from a DSRL-format dataset.

Per-transition labels (``TransitionData.with_labels``) ride along: a label is one tensor indexed
like the transitions, and every sampled ``Batch`` carries its rows in ``Batch.labels`` under the
same name, drawn by the same indices (CCAC's hindsight budgets κ_t and κ_{t+1}, from
``TransitionData.cost_to_go``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from o3bench.algorithms.core.budget import not_done as continuation_mask


@dataclass
class Batch:
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    costs: torch.Tensor
    next_obs: torch.Tensor
    terminals: torch.Tensor  # 1.0 where the episode really ended
    timeouts: torch.Tensor | None = None  # 1.0 where a time limit cut the episode (algorithms.core.budget decides its use)
    labels: dict[str, torch.Tensor] = field(default_factory=dict)  # per-transition labels (TransitionData.with_labels)

    def not_done(self, time_limits: str) -> torch.Tensor:
        """Continuation mask of the backup under ``time_limits`` (see ``algorithms.core.budget``)."""
        return continuation_mask(self.terminals, self.timeouts, time_limits)


class TransitionData:
    """The dataset as tensors, with per-episode bookkeeping for filters such as BC-Safe's."""

    def __init__(self, observations, actions, rewards, costs, next_observations, terminals, timeouts) -> None:
        self.obs = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        self.actions = torch.as_tensor(np.asarray(actions, dtype=np.float32))
        self.rewards = torch.as_tensor(np.asarray(rewards, dtype=np.float32))
        self.costs = torch.as_tensor(np.asarray(costs, dtype=np.float32))
        self.next_obs = torch.as_tensor(np.asarray(next_observations, dtype=np.float32))
        self.terminals = torch.as_tensor(np.asarray(terminals, dtype=np.float32))
        self.timeouts = np.asarray(timeouts, dtype=bool)
        self.timeout_flags = torch.as_tensor(self.timeouts.astype(np.float32))
        self._terminal_flags = np.asarray(terminals, dtype=bool)
        self.labels: dict[str, torch.Tensor] = {}

    @classmethod
    def from_dataset(cls, ds, action_scale: float = 1.0) -> "TransitionData":
        """The dataset's transitions, actions divided by ``action_scale`` (the task's action bound,
        ``TaskSpec.action_high``), so an algorithm trains in [-1, 1] whatever the env's box."""
        actions = ds.actions if action_scale == 1.0 else np.asarray(ds.actions) / np.float32(action_scale)
        return cls(ds.observations, actions, ds.rewards, ds.costs, ds.next_observations, ds.terminals, ds.timeouts)

    def __len__(self) -> int:
        return len(self.rewards)

    def episode_ids(self) -> np.ndarray:
        ends = self._terminal_flags | self.timeouts
        ends[-1] = True
        return np.concatenate([[0], np.cumsum(ends)[:-1]])

    def start_indices(self) -> np.ndarray:
        """Index of each episode's first transition: its observation is a draw from the start-state
        distribution, where a policy's value (and so the Lagrangian) is defined."""
        ends = self._terminal_flags | self.timeouts
        return np.flatnonzero(np.concatenate([[True], ends[:-1]]))

    def episode_costs(self) -> np.ndarray:
        """Undiscounted cost return of the episode each transition belongs to."""
        ids = self.episode_ids()
        per_episode = np.bincount(ids, weights=self.costs.numpy().astype(np.float64))
        return per_episode[ids]

    def cost_to_go(self) -> np.ndarray:
        """Undiscounted cost still to come in each transition's own episode, its step included:
        sum_{t' >= t} c_t' up to the episode's end (a terminal or a timeout), float64."""
        ids = self.episode_ids()
        costs = self.costs.numpy().astype(np.float64)
        total = np.bincount(ids, weights=costs)[ids]
        before = np.cumsum(costs) - costs  # cost of all earlier transitions, this episode's and others'
        first = np.concatenate([[0], np.flatnonzero(np.diff(ids)) + 1])  # each episode's first index
        return total - (before - before[first][ids])

    def with_labels(self, **labels) -> "TransitionData":
        """A copy (sharing the tensors) whose batches also carry these per-transition labels."""
        out = object.__new__(TransitionData)
        out.__dict__.update(self.__dict__)
        out.labels = dict(getattr(self, "labels", {}))
        for name, value in labels.items():
            t = torch.as_tensor(np.asarray(value, dtype=np.float32))
            if t.shape[0] != len(self):
                raise ValueError(f"label {name!r} has {t.shape[0]} rows for {len(self)} transitions")
            out.labels[name] = t
        return out

    def subset(self, mask: np.ndarray) -> "TransitionData":
        idx = torch.as_tensor(np.flatnonzero(mask))
        out = object.__new__(TransitionData)
        for name in ("obs", "actions", "rewards", "costs", "next_obs", "terminals"):
            setattr(out, name, getattr(self, name)[idx])
        out.timeouts = self.timeouts[idx.numpy()]
        out.timeout_flags = self.timeout_flags[idx]
        out._terminal_flags = self._terminal_flags[idx.numpy()]
        out.labels = {k: v[idx] for k, v in getattr(self, "labels", {}).items()}
        return out

    def to(self, device: str | torch.device) -> "TransitionData":
        """A copy whose tensors (labels too) live on ``device``; the bookkeeping arrays stay numpy.
        On the device the data already lives on, ``self``."""
        device = torch.device(device)
        if self.obs.device == device:
            return self
        out = object.__new__(TransitionData)
        out.__dict__.update(self.__dict__)
        for name in ("obs", "actions", "rewards", "costs", "next_obs", "terminals", "timeout_flags"):
            setattr(out, name, getattr(self, name).to(device))
        out.labels = {k: v.to(device) for k, v in getattr(self, "labels", {}).items()}
        return out

    def obs_stats(self, eps: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
        return self.obs.mean(0), self.obs.std(0) + eps

    def sample(self, batch_size: int, generator: torch.Generator) -> Batch:
        idx = torch.randint(len(self), (batch_size,), generator=generator).to(self.obs.device)  # CPU generator
        return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.costs[idx], self.next_obs[idx],
                     self.terminals[idx], self.timeout_flags[idx],
                     {k: v[idx] for k, v in getattr(self, "labels", {}).items()})
