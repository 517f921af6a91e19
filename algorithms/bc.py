"""Behaviour cloning baselines, as in OSRL (Liu et al. 2023, `osrl/algorithms/bc.py`).

BC-All clones every transition; BC-Safe clones only the transitions of trajectories whose
undiscounted cost return is within the cost limit (one model per limit). OSRL defaults: MSE loss,
actor lr 1e-3, batch 512, 2 x 256 ReLU MLP, 100k steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from o3bench.algorithms.base import Algorithm, BaseConfig, doc
from o3bench.algorithms.core.networks import DeterministicActor
from o3bench.algorithms.core.sampling import Batch, TransitionData


@dataclass
class BCConfig(BaseConfig):
    batch_size: int = doc("transitions per gradient step", 512)
    hidden: int = doc("width of the 2-layer MLP", 256)
    lr: float = doc("Adam learning rate", 1e-3)
    state_norm: bool = doc("normalise states with the dataset mean and std (OSRL: off)", False)


class BCAll(Algorithm):
    name = "bc_all"
    Config = BCConfig
    cost_limit_in_training = False
    devices = ("cpu", "cuda")

    def select(self, data: TransitionData) -> np.ndarray:
        return np.ones(len(data), dtype=bool)

    def prepare(self, data: TransitionData) -> TransitionData:
        mask = self.select(data)
        if not mask.any():
            raise ValueError(f"{self.name}: no transition of the dataset qualifies (cost limit {self.ctx.cost_limit})")
        data = data.subset(mask) if not mask.all() else data
        if self.config.state_norm:
            self.obs_mean, self.obs_std = data.obs_stats()
        else:
            self.obs_mean, self.obs_std = torch.zeros(self.ctx.obs_dim), torch.ones(self.ctx.obs_dim)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.actor = DeterministicActor(self.ctx.obs_dim, self.ctx.act_dim, self.config.hidden)
        self.opt = torch.optim.Adam(self.actor.parameters(), lr=self.config.lr)
        self.kept_fraction = float(mask.mean())
        return data

    def update(self, batch: Batch) -> dict[str, float]:
        pred = self.actor((batch.obs - self.obs_mean) / self.obs_std)
        loss = F.mse_loss(pred, batch.actions)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.steps_done += 1
        return self.check_finite(bc_loss=loss.detach())

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget=None) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device).unsqueeze(0)
        return self.actor((x - self.obs_mean) / self.obs_std)[0].cpu().numpy()

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets=None, rows=None) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        return self.actor((x - self.obs_mean) / self.obs_std).cpu().numpy()

    def move_tensors(self, device: torch.device) -> None:
        self.obs_mean, self.obs_std = self.obs_mean.to(device), self.obs_std.to(device)

    def modules(self) -> dict:
        return {"actor": self.actor, "opt": self.opt}

    def extra_state(self) -> dict:
        return {"obs_mean": self.obs_mean, "obs_std": self.obs_std}

    def load_extra_state(self, state: dict) -> None:
        self.obs_mean, self.obs_std = state["obs_mean"], state["obs_std"]

    def report(self) -> dict:
        return {"kept_fraction": self.kept_fraction}


class BCSafe(BCAll):
    name = "bc_safe"
    cost_limit_in_training = True

    def select(self, data: TransitionData) -> np.ndarray:
        return data.episode_costs() <= self.ctx.cost_limit
