"""FISOR: feasibility-guided safe offline RL with a diffusion policy (Zheng et al., ICLR 2024).

Safety is a hard constraint: no cost limit enters training. A feasibility critic, learned by
Hamilton-Jacobi reachability on the data, marks the states from which every in-data action keeps
out of the unsafe set (V_h ≤ 0); a diffusion policy is fitted by weighted regression, seeking
reward inside the feasible region and imitating the safest in-data actions outside it. One model
serves every cost limit (``reference/algorithms.md`` §6 and §15).

Sources: the paper, and its public code ``github.com/ZhengYinan-AIR/FISOR`` (JAX/Flax on jaxrl5:
``jaxrl5/agents/fisor/fisor.py``, ``jaxrl5/networks/{diffusion,resnet,mlp}.py``,
``jaxrl5/data/dsrl_datasets.py``, ``configs/train_config.py``) for every default below. No line of
it is used here; facts only.

Signals (per sampled transition):

- h = +cost_scale (25) if c > 0 else −1, the hard-constraint signal of the feasibility critic;
- r scaled by T/(R_max − R_min) (DSRL's reference returns, T the episode length).

One gradient step, in the JAX code's order (``FISOR.update``): the batch is split into
``actor_updates_per_step`` equal parts and

1. **Actor**, once per part. A DDPM noise-prediction model ε_θ(s, a_t, t)
   (``algorithms.core.diffusion``: LN-ResNet, 3 blocks of width 256 with 4× expansion, dropout 0.1,
   mish, LayerNorm, learnable 64-d Fourier time features, condition MLP (128, 128); 5 steps of the
   VP schedule) minimises mean_i w_i · ‖ε_θ(s_i, a_t, t) − ε‖², t uniform on the steps, with

       w = 1[V_h > 0] · min(exp(5 (V_h − Q_h)), 150) + 1[V_h ≤ 0 ∧ Q_h ≤ 0] · min(exp(3 (Q − V)), 100)

   read from the target critics and the current value nets before this step's critic updates:
   where the state is infeasible, the actions that most reduce the violation; where it is
   feasible, reward-weighted imitation of the feasible actions only. After each actor update an
   EMA copy (rate 0.001) follows it; the EMA copy acts.
2. **Values**, on the first ``critic_batch_size`` transitions: V by IQL's expectile 0.9 of
   min(Q1, Q2) (target critic) − V; V_h by the *reversed* expectile, weight 0.9 where
   Q_h < V_h, so V_h sits near the least Q_h among the data's actions (Q_h from the target
   feasibility critic, max over its 2 heads: pessimistic).
3. **Critics**, same transitions: Q regresses on r + γ·mask·V(s'); Q_h on
   (1 − γ)·h + γ·max(h, V_h(s')) where the backup continues and h where it stops (MSE, mean over
   heads), values from step 2. Then Polyak τ = 0.005 on both target critics.

``act``: 16 candidate actions from the EMA model (ancestral sampling, clipped to [−1, 1] after
every step), the one with the least Q_h (target feasibility critic) is played. The sampler's noise
comes from a generator that ``begin_episode(episode_seed)`` re-seeds, so evaluation is
deterministic.

Optimisation: Adam, lr 3e-4 everywhere; the actor's lr cosine-decays to 0 over
``actor_decay_steps`` actor updates; γ 0.99.

Budget. The paper trains 1M steps of batch 2048 (two actor updates on halves, critics on the first
256) with the decay over 3e6 actor updates. On o3bench's 2-core CPU machine one such step costs
about five times o3bench's default one (``bench/perf/fisor.py``) and the run fifty times, so the
default is o3bench's budget: 100k steps, batch 256, one actor update per step, critics on the same
256, and the cosine decay over the run's own actor updates. The paper's setting is
``total_steps = 1000000, batch_size = 2048, actor_updates_per_step = 2, critic_batch_size = 256,
actor_decay_steps = 3000000`` (docs/algorithms/fisor.md has the measured speeds of both).

Where o3bench departs from the JAX code (docs/algorithms/fisor.md says why):

- *Time limits*: jaxrl5 stops every backup at ``terminals | timeouts``; here the house rule
  (``algorithms.core.budget``) applies, ``time_limits = "bootstrap"`` by default (only real
  terminals stop the backup); ``"terminal"`` is the JAX code's rule.
- *Framework and random numbers*: PyTorch with explicit generators (dropout masks too), so the
  numbers are not JAX's draw for draw. Initial weights are drawn from the distributions Flax uses
  (Xavier-uniform MLP layers, LeCun-normal ResNet blocks, zero biases, LayerNorm ε 1e-6).
- *Reward range*: a task without DSRL reference returns scales rewards by T over the span of the
  dataset's episode returns (recorded in the report); jaxrl5 requires the reference returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

from o3bench.algorithms.base import Algorithm, BaseConfig, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import check_time_limits
from o3bench.algorithms.core.candidates import Candidates
from o3bench.algorithms.core.diffusion import SCHEDULES, NoiseMLPResNet, NoiseSchedule, ddpm_sample
from o3bench.algorithms.core.ensemble import CriticEnsemble, frozen_copy, soft_update_
from o3bench.algorithms.core.sampling import Batch, TransitionData


@dataclass
class FISORConfig(BaseConfig):
    total_steps: int = doc("gradient steps of the whole run (paper 1,000,000; o3bench's budget 100,000)", 100_000)
    batch_size: int = doc("transitions sampled per step, split evenly among the actor updates (paper 2048)", 256)
    actor_updates_per_step: int = doc("actor updates per step, each on its share of the batch (paper 2)", 1)
    critic_batch_size: int = doc("the critics and value nets train on the batch's first this many (paper 256)", 256)
    tau: float = doc("Polyak rate of the target critics", 0.005)
    actor_tau: float = doc("rate of the actor's EMA copy (the one that acts)", 0.001)
    actor_lr: float = doc("Adam learning rate of the diffusion actor, before the cosine decay", 3e-4)
    critic_lr: float = doc("Adam learning rate of the reward and feasibility critics", 3e-4)
    value_lr: float = doc("Adam learning rate of V and V_h", 3e-4)
    actor_decay_steps: int = doc("actor updates over which the actor lr cosine-decays to 0; 0: the run's own "
                                 "(total_steps x actor_updates_per_step); paper 3,000,000", 0)
    cost_scale: float = doc("h = cost_scale where c > 0, else -1 (paper 25)", 25.0)
    reward_scale: float = doc("rewards are multiplied by this; 0: T / (R_max - R_min) of the task", 0.0)
    expectile: float = doc("IQL expectile of V against min(Q1, Q2)", 0.9)
    feasibility_expectile: float = doc("reversed expectile of V_h: weight where Q_h < V_h", 0.9)
    cost_temperature: float = doc("infeasible states: weight exp(cost_temperature (V_h - Q_h))", 5.0)
    reward_temperature: float = doc("feasible states: weight exp(reward_temperature (Q - V))", 3.0)
    cost_weight_max: float = doc("cap of the infeasible states' weight (paper cost_ub 150)", 150.0)
    reward_weight_max: float = doc("cap of the feasible states' weight", 100.0)
    num_qs: int = doc("heads of each of the two critics (reward: min; feasibility: max)", 2)
    critic_hidden: int = doc("width of the critics' and value nets' hidden layers (ReLU)", 256)
    critic_layers: int = doc("hidden layers of the critics and value nets", 2)
    diffusion_steps: int = doc("denoising steps T of the DDPM", 5)
    beta_schedule: str = doc("noise schedule: vp, cosine or linear (algorithms.core.diffusion)", "vp")
    actor_width: int = doc("width of the LN-ResNet noise model", 256)
    actor_blocks: int = doc("residual blocks of the noise model", 3)
    actor_dropout: float = doc("dropout rate in the residual blocks", 0.1)
    actor_layer_norm: bool = doc("LayerNorm at the start of each residual block", True)
    time_dim: int = doc("size of the learnable Fourier features of the diffusion step", 64)
    cond_hidden: int = doc("width of the condition MLP's two layers on the time features", 128)
    num_candidates: int = doc("actions sampled per decision; the least Q_h is played", 16)
    ddpm_temperature: float = doc("scale of the sampler's noise", 1.0)
    action_clip_eps: float = doc("dataset actions are clipped to +-(1 - eps) (jaxrl5 clip_to_eps)", 1e-5)
    time_limits: str = doc("'bootstrap': timeouts bootstrap; 'terminal': the JAX code's masks = 1 - (terminals | timeouts)",
                           "bootstrap")

    def validate(self) -> None:
        super().validate()
        check_time_limits(self.time_limits)
        if self.beta_schedule not in SCHEDULES:
            raise ValueError(f"beta_schedule = {self.beta_schedule!r} is not one of {', '.join(SCHEDULES)}")
        for name in ("actor_updates_per_step", "critic_batch_size", "num_qs", "critic_hidden", "critic_layers",
                     "diffusion_steps", "actor_width", "actor_blocks", "time_dim", "cond_hidden", "num_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.batch_size % self.actor_updates_per_step:
            raise ValueError(f"batch_size {self.batch_size} does not split into {self.actor_updates_per_step} "
                             "equal actor batches")
        if self.critic_batch_size > self.batch_size:
            raise ValueError(f"critic_batch_size {self.critic_batch_size} exceeds batch_size {self.batch_size}")
        if self.time_dim % 2:
            raise ValueError(f"time_dim must be even, got {self.time_dim}")
        for name in ("expectile", "feasibility_expectile"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        for name in ("tau", "actor_tau"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.actor_dropout < 1.0:
            raise ValueError(f"actor_dropout must be in [0, 1), got {self.actor_dropout}")
        if self.actor_decay_steps < 0 or self.reward_scale < 0 or self.cost_scale <= 0:
            raise ValueError("actor_decay_steps and reward_scale must be >= 0 and cost_scale > 0")


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL: |τ − 1[diff < 0]|·diff², diff = Q − V (V fits an upper expectile of Q)."""
    return torch.where(diff > 0, expectile, 1.0 - expectile) * diff.square()


def reversed_expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """FISOR's V_h loss: weight ``expectile`` where diff = Q_h − V_h < 0, so V_h fits a lower
    expectile of Q_h (near the least Q_h of the data's actions)."""
    return torch.where(diff < 0, expectile, 1.0 - expectile) * diff.square()


def feasibility_target(h: torch.Tensor, v_h_next: torch.Tensor, not_done: torch.Tensor, gamma: float) -> torch.Tensor:
    """The discounted reachability backup: (1 − γ)h + γ·max(h, V_h(s')) where the backup goes on, h where it stops."""
    go_on = (1.0 - gamma) * h + gamma * torch.maximum(h, v_h_next)
    return not_done * go_on + (1.0 - not_done) * h


def actor_weights(q: torch.Tensor, v: torch.Tensor, q_h: torch.Tensor, v_h: torch.Tensor, cfg: FISORConfig) -> torch.Tensor:
    """Per-sample weights of the diffusion loss: the safest actions in infeasible states (V_h > 0),
    advantage-weighted feasible actions (Q_h ≤ 0) in feasible ones, 0 for the rest."""
    infeasible = v_h > 0
    feasible = (v_h <= 0) & (q_h <= 0)
    w_cost = torch.exp(cfg.cost_temperature * (v_h - q_h)).clamp(max=cfg.cost_weight_max)
    w_reward = torch.exp(cfg.reward_temperature * (q - v)).clamp(max=cfg.reward_weight_max)
    zero = torch.zeros_like(q)
    return torch.where(infeasible, w_cost, zero) + torch.where(feasible, w_reward, zero)


@torch.no_grad()
def _init_like_flax(ens: CriticEnsemble) -> CriticEnsemble:
    """jaxrl5's MLP critics: Xavier-uniform kernels, zero biases (per head)."""
    for layer in ens.linear_layers():
        bound = math.sqrt(6.0 / (layer.in_features + layer.out_features))
        nn.init.uniform_(layer.weight, -bound, bound)
        nn.init.zeros_(layer.bias)
    return ens


def _adam(params, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, fused=True)


class FISOR(Algorithm):
    name = "fisor"
    description = ("FISOR (ICLR 2024): feasibility critic by reachability + feasibility-weighted diffusion policy; "
                   "one model for every limit")
    Config = FISORConfig
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")
    cost_limit_in_training = False  # hard constraint: one model for every cost limit

    # -- setup

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        self.reward_scale, self.reward_scale_source = self._reward_scale(data)
        self.schedule = NoiseSchedule(cfg.diffusion_steps, cfg.beta_schedule)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.actor = NoiseMLPResNet(ctx.obs_dim, ctx.act_dim, cfg.actor_width, cfg.actor_blocks, 4,
                                        cfg.actor_dropout, cfg.actor_layer_norm, cfg.time_dim,
                                        (cfg.cond_hidden, cfg.cond_hidden))
            # Heads [reward x num_qs | feasibility x num_qs] share their input: one ensemble.
            self.critic = _init_like_flax(CriticEnsemble(ctx.obs_dim, ctx.act_dim, 2 * cfg.num_qs, cfg.critic_hidden,
                                                         cfg.critic_layers))
            # V and V_h, state-only: an ensemble of 2 heads with no action input.
            self.values = _init_like_flax(CriticEnsemble(ctx.obs_dim, 0, 2, cfg.critic_hidden, cfg.critic_layers))
        self.actor_ema = frozen_copy(self.actor)
        self.critic_target = frozen_copy(self.critic)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.value_opt = _adam(self.values.parameters(), cfg.value_lr)
        self.actor_updates = 0
        self.decay_steps = cfg.actor_decay_steps or cfg.total_steps * cfg.actor_updates_per_step
        self.eval_generator = torch.Generator().manual_seed(self.seed)
        return data

    def _reward_scale(self, data: TransitionData) -> tuple[float, str]:
        cfg, ctx = self.config, self.ctx
        if cfg.reward_scale > 0:
            return float(cfg.reward_scale), "config reward_scale"
        if ctx.reward_range is not None:
            lo, hi = ctx.reward_range
            if hi > lo:
                return ctx.episode_len / (hi - lo), "T / (R_max - R_min) of the task (DSRL reference returns)"
        ids = data.episode_ids()
        returns = np.bincount(ids, weights=data.rewards.numpy().astype(np.float64))
        span = float(returns.max() - returns.min()) if len(returns) else 0.0
        if span > 0:
            return ctx.episode_len / span, "T / (max - min) of the dataset's episode returns (the task has no reward range)"
        return 1.0, "1 (no reward range and the dataset's episode returns are all equal)"

    # -- the networks' readings

    def _split_heads(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(2·num_qs, …) heads -> (Q = min of the reward heads, Q_h = max of the feasibility heads)."""
        n = self.config.num_qs
        return q[:n].amin(0), q[n:].amax(0)

    def _state_values(self, obs: torch.Tensor) -> torch.Tensor:
        """(2, B): V and V_h."""
        return self.values(obs, obs.new_empty(obs.shape[0], 0))

    def _actor_lr(self) -> float:
        k = min(self.actor_updates, self.decay_steps)
        return self.config.actor_lr * 0.5 * (1.0 + math.cos(math.pi * k / self.decay_steps))

    # -- one gradient step

    def signal(self, costs: torch.Tensor) -> torch.Tensor:
        """The hard-constraint signal h: +cost_scale where the step costs, −1 where it does not."""
        return torch.where(costs > 0, self.config.cost_scale, -1.0)

    @torch.no_grad()
    def targets(self, batch: Batch) -> torch.Tensor:
        """(2, critic_batch_size): the reward and the feasibility backups of the batch's first
        transitions, from the value nets as they are now."""
        cfg = self.config
        c = slice(0, cfg.critic_batch_size)
        v_next = self._state_values(batch.next_obs[c])
        not_done = batch.not_done(cfg.time_limits)[c]
        target_q = self.reward_scale * batch.rewards[c] + cfg.gamma * not_done * v_next[0]
        target_q_h = feasibility_target(self.signal(batch.costs[c]), v_next[1], not_done, cfg.gamma)
        return torch.stack([target_q, target_q_h])

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, gen = self.config, self.generator
        lim = 1.0 - cfg.action_clip_eps
        actions = batch.actions.clamp(-lim, lim)

        # 1. Actor updates, each on its share of the batch; weights from this step's critics.
        per = batch.obs.shape[0] // cfg.actor_updates_per_step
        for k in range(cfg.actor_updates_per_step):
            obs_k, act_k = batch.obs[k * per:(k + 1) * per], actions[k * per:(k + 1) * per]
            with torch.no_grad():
                q, q_h = self._split_heads(self.critic_target(obs_k, act_k))
                v, v_h = self._state_values(obs_k)
                weights = actor_weights(q, v, q_h, v_h, cfg)
            steps = self.schedule.sample_steps(per, gen)
            noise = on_device.normal(act_k.shape, gen, act_k.device)
            eps = self.actor(obs_k, self.schedule.noisy(act_k, steps, noise), steps, gen)
            actor_loss = ((eps - noise).square().sum(-1) * weights).mean()
            for group in self.actor_opt.param_groups:
                group["lr"] = self._actor_lr()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.actor_updates += 1
            soft_update_([self.actor_ema], [self.actor], cfg.actor_tau)

        # 2-3. Values, then critics, on the batch's first critic_batch_size transitions.
        c = slice(0, cfg.critic_batch_size)
        obs, act = batch.obs[c], actions[c]
        with torch.no_grad():
            q_t, q_h_t = self._split_heads(self.critic_target(obs, act))
        v_all = self._state_values(obs)
        value_loss = expectile_loss(q_t - v_all[0], cfg.expectile).mean()
        feas_value_loss = reversed_expectile_loss(q_h_t - v_all[1], cfg.feasibility_expectile).mean()
        self.value_opt.zero_grad(set_to_none=True)
        (value_loss + feas_value_loss).backward()
        self.value_opt.step()

        targets = self.targets(batch)
        heads = self.critic(obs, act).view(2, cfg.num_qs, -1)
        critic_loss = (heads[0] - targets[0]).square().mean()
        feas_critic_loss = (heads[1] - targets[1]).square().mean()
        self.critic_opt.zero_grad(set_to_none=True)
        (critic_loss + feas_critic_loss).backward()
        self.critic_opt.step()
        soft_update_([self.critic_target], [self.critic], cfg.tau)

        self.steps_done += 1
        return self.check_finite(
            actor_loss=actor_loss.detach(), weight_mean=weights.mean(), infeasible_fraction=(v_h > 0).float().mean(),
            value_loss=value_loss.detach(), feasibility_value_loss=feas_value_loss.detach(),
            critic_loss=critic_loss.detach(), feasibility_critic_loss=feas_critic_loss.detach(),
            q_h=q_h_t.mean(), v_h=v_all[1].detach().mean(), actor_lr=torch.tensor(self.actor_opt.param_groups[0]["lr"]))

    # -- acting

    def begin_episode(self, episode_seed: int) -> None:
        self.eval_generator = torch.Generator().manual_seed(int(episode_seed))

    @torch.no_grad()
    def select_actions(self, obs: torch.Tensor, generator: torch.Generator | Sequence[torch.Generator]) -> torch.Tensor:
        """(B, obs_dim) -> (B, act_dim): ``num_candidates`` EMA-model samples per state, the one
        with the least Q_h (target feasibility critic) kept. With B generators, state b's samples
        draw their noise from generator b."""
        cfg = self.config
        rep = obs.repeat_interleave(cfg.num_candidates, dim=0)
        acts = ddpm_sample(self.actor_ema, rep, self.ctx.act_dim, self.schedule, generator,
                           cfg.ddpm_temperature, clip=1.0)
        cand = Candidates(obs, rep, acts, cfg.num_candidates)
        _, q_h = self._split_heads(self.critic_target.forward_repeated(obs, acts, cand.n))
        return cand.argbest(-q_h)

    def act(self, obs: np.ndarray, budget=None) -> np.ndarray:
        x = on_device.states(obs, self.device).unsqueeze(0)
        return on_device.to_numpy(self.select_actions(x, self.eval_generator)[0])

    def begin_episodes(self, episode_seeds) -> None:
        self.row_generators = [torch.Generator().manual_seed(int(s)) for s in episode_seeds]

    def act_batch(self, obs: np.ndarray, budgets=None, rows=None) -> np.ndarray:
        x = on_device.states(obs, self.device)
        rows = range(len(x)) if rows is None else rows
        return on_device.to_numpy(self.select_actions(x, [self.row_generators[i] for i in rows]))

    def move_tensors(self, device: torch.device) -> None:
        self.schedule.to(device)

    # -- checkpoint and report

    def modules(self) -> dict:
        return {"actor": self.actor, "actor_ema": self.actor_ema, "critic": self.critic,
                "critic_target": self.critic_target, "values": self.values, "actor_opt": self.actor_opt,
                "critic_opt": self.critic_opt, "value_opt": self.value_opt}

    def extra_state(self) -> dict:
        return {"actor_updates": self.actor_updates}

    def load_extra_state(self, state: dict) -> None:
        self.actor_updates = int(state["actor_updates"])

    def report(self) -> dict:
        return {"reward_scale": self.reward_scale, "reward_scale_source": self.reward_scale_source,
                "actor_updates": self.actor_updates, "actor_decay_steps": self.decay_steps,
                "final_actor_lr": self._actor_lr(), "beta_schedule": self.schedule.kind,
                "betas": [round(float(b), 8) for b in self.schedule.betas]}
