"""CAPS: Constraint-Adaptive Policy Switching (Chemingui, Deshwal, Wei, Fern & Doppa, AAAI 2025,
arXiv 2412.18946), in both of the paper's variants: ``caps`` (IQL, the default) and ``caps_sac``
(SAC+BC). Facts from ``reference/algorithms.md`` §4; the public code (github.com/yassineCh/CAPS,
no license) was not copied.

CAPS trains once, without the cost limit: a shared-trunk actor with H heads, head 0 greedy for
reward, head H−1 greedy for (negative) cost, the middle heads in between, plus a reward critic
and a cost critic. At test time, at every step, it switches between the heads on the budget left:

1. b_t = max(B_t, 0)·(1 − γ^{T−t}) / ((1 − γ)(T − t)), B_t = κ − C_{<t} (``per_step_budget``);
2. each head proposes its deterministic action a_k;
3. Ĉ_k = −min over the cost twins of Q_{−c}(s, a_k) (pessimistic: the larger cost);
4. F = {k : Ĉ_k < b_t}; play argmax_{k∈F} Q_r(s, a_k), else argmin_k Ĉ_k (``select_head``). The
   public CAPS(SAC+BC) code tests max(Ĉ_k, 0) < b_t, so with the budget spent no head is feasible;
   ``clip_cost_at_zero`` (default: on for ``caps_sac``, off for ``caps``, as each public variant).

So one model serves every κ (``cost_limit_in_training = False``): the grid trains it once per
(task, seed, config) and evaluates it at each limit (bench/runner.py).

**CAPS(IQL)**, one gradient step (``CAPS.update``), all networks 2 × ``hidden`` (512) ReLU:

1. V_r, V_c ← expectile_τ(Q̄_x(s, a) − V_x(s)), τ = 0.7, Q̄ the min over the target twins;
2. Q_r ← MSE to r·reward_scale + γ·m·V_r(s'), Q_{−c} ← MSE to −c + γ·m·V_c(s');
3. heads: advantage-weighted regression, w_r = min(exp(β·A_r), 100), w_c = min(exp(β_c·A_c), 100),
   A_x = Q̄_x − V_x; head 0 weighs by w_r, head H−1 by w_c, middle head k by
   w_r + (k/((H−1)/2))·w_c (``head_mix``); loss −w·log π_k(a|s) averaged over heads and batch;
4. Polyak τ = 0.005 on the critics.

The actor is Gaussian with a tanh-bounded mean per head and one learned log-std vector per head
(state-independent, clamped to [−20, 2], as IQL's policy; ``MultiHeadGaussianActor``). Adam 3e-4
everywhere, batch 512, γ 0.99, 100k steps, H = 2, β = β_c = 3.

**CAPS(SAC+BC)** (``CAPSSAC.update``): a squashed-Gaussian multi-head actor (per head a mean and a
state-dependent log-std; ``MultiHeadSquashedGaussianActor``), reward and cost critics of 2 sides ×
``num_q`` (2) heads each.

1. Critics: for every head k, a'_k ~ π_k(s'); y_r,k = r·reward_scale + γ·m·min Q̄_r(s', a'_k) −
   α·log π_k(a'_k|s'), y_c,k = −c + γ·m·min Q̄_{−c}(s', a'_k) − α·log π_k(a'_k|s'), the entropy
   term outside γ·m and in both backups as in the public capssac.py (``entropy_backup = "public"``;
   ``"soft_reward"`` is SAC's soft backup, inside γ·m of the reward backup only); each critic head's
   loss is its MSE averaged over the H backups (one critic per objective, shared by the heads);
2. actor: Σ_k [α·log π_k − (2.5/mean|q_k|)·mean q_k + MSE(a_k, a)], a_k ~ π_k(s) reparameterised,
   q_k = Q_r + (k/((H−1)/2))·Q_{−c} for k < H−1, q_{H−1} = Q_{−c} (the same ``head_mix``);
3. temperature α, learned, init 0.1, target entropy −|A|;
4. Polyak τ on the critics. Adam: actor 1e-4, critics 1e-3, α 1e-4.

Where o3bench differs from the public code, and why (no switch restores these; no published number
depends on them that we know of):

- *Per-head log-std is a registered, optimised parameter.* The public code keeps the heads' log-std
  tensors in a plain Python list, so they are never in ``parameters()``, never optimised, and the
  std stays 1 (exp 0) however the data looks; the log-likelihood weighted by the heads' advantages
  then reduces to a weighted MSE plus a constant. Here they are one (H, |A|) ``nn.Parameter``
  (``tests/test_caps.py`` checks every head's log-std receives a gradient).
- *The actor's LR schedule runs over the actual training length.* The public code anneals the
  actor's learning rate with a cosine over 1e6 steps while training 1e5, so it ends at 97.6 % of
  its start; IQL's schedule (Kostrikov et al. 2022) is a cosine over the training run. Here
  ``actor_schedule = "cosine"`` anneals over ``total_steps`` (to 0 at the last step);
  ``"none"`` keeps it constant, which is what the public code's runs effectively did.
- *The SAC temperature loss is SAC's*: −log α·(log π + target entropy), detached, averaged over
  heads and batch, stepped every update. The public ``alpha_loss`` is broken and unused.
- *Time limits* enter the backups through ``algorithms.core.budget`` like every algorithm here
  (the mask m above): ``time_limits = "bootstrap"`` (default) stops the backup only at real
  terminals; ``"terminal"`` is OSRL's done = terminals | timeouts. The per-step budget b_t follows
  the same rule, so Ĉ_k and b_t are the same kind of quantity: ``"terminal"`` gives the paper's
  formula exactly; ``"bootstrap"`` gives the remaining budget spread evenly over the T − t steps
  left and discounted over the infinite horizon the bootstrapped critic estimates,
  max(B_t, 0)/((T − t)(1 − γ)).
- *Reward scale* 0.1 in the backups, as both public configs (``capsiql_configs.py``,
  ``capssac_configs.py``). Costs are unscaled.
- *The IQL targets read V after this step's expectile update* (the IQL paper's order); the public
  ``train_one_step`` reads V(s') before it. One step of V's lag, no measured effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

from o3bench.algorithms.base import Algorithm, BaseConfig, BudgetState, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import check_time_limits, cost_threshold
from o3bench.algorithms.core.ensemble import CriticEnsemble, ValueEnsemble, frozen_copy, set_requires_grad, soft_update_
from o3bench.algorithms.core.sampling import Batch, TransitionData

ACTOR_SCHEDULES = ("cosine", "none")
ENTROPY_BACKUPS = ("public", "soft_reward")
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


# ------------------------------------------------------------------ the test-time switch (both variants)

def per_step_budget(remaining: float, step: int, episode_len: int, gamma: float,
                    time_limits: str = "terminal") -> float:
    """b_t: the budget left, B_t = κ − C_{<t}, as a cost value comparable with the cost critic's.

    Spread evenly over the T − t steps left, max(B_t, 0)/(T − t) per step, discounted as the critic's
    backup sees it (``algorithms.core.budget.cost_threshold``): under ``"terminal"`` this is the
    paper's max(B_t, 0)(1 − γ^{T−t})/((1 − γ)(T − t)); under ``"bootstrap"`` max(B_t, 0)/((T − t)(1 − γ)).
    Past the episode's length (T − t < 1) one step is left."""
    steps_left = max(int(episode_len) - int(step), 1)
    return cost_threshold(max(float(remaining), 0.0), gamma, steps_left, time_limits).value


def select_head(q_reward: torch.Tensor, cost: torch.Tensor, budget: float, clip_at_zero: bool = False) -> int:
    """The head to play: the highest-Q_r head among those whose pessimistic cost Ĉ_k is below the
    budget (strictly, as the paper's F = {k : Ĉ_k < b_t}), else the least costly head.

    ``clip_at_zero`` tests max(Ĉ_k, 0) < b_t instead, as the public CAPS(SAC+BC) code does: it
    differs only once the budget is spent (b_t = 0), where a head whose critic errs below zero
    (Ĉ_k < 0) would otherwise count as feasible and the reward-greedy head could play."""
    feasible = (cost.clamp(min=0.0) if clip_at_zero else cost) < budget
    if bool(feasible.any()):
        return int(torch.where(feasible, q_reward, torch.full_like(q_reward, -math.inf)).argmax())
    return int(cost.argmin())


def head_mix(num_heads: int) -> torch.Tensor:
    """(H, 2) weights of the (reward, cost) terms per head: head 0 (1, 0), head H−1 (0, 1), middle
    head k (1, k/((H−1)/2)). The IQL variant mixes the advantage weights exp(β A_r), exp(β_c A_c) by
    it, the SAC variant the critics Q_r, Q_{−c}."""
    if num_heads < 2:
        raise ValueError(f"CAPS needs at least 2 heads (a reward and a cost head), got {num_heads}")
    mix = torch.zeros(num_heads, 2)
    mix[0, 0] = 1.0
    mix[-1, 1] = 1.0
    for k in range(1, num_heads - 1):
        mix[k] = torch.tensor([1.0, k / ((num_heads - 1) / 2)])
    return mix


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric square |τ − 1(u < 0)|·u², u = Q̄ − V, averaged over the last axis: with τ > 0.5
    V is pushed above the mean of Q̄ over the data's actions, towards their upper expectile."""
    weight = torch.where(diff > 0, expectile, 1.0 - expectile)
    return (weight * diff.pow(2)).mean(-1)


def advantage_weights(advantage: torch.Tensor, betas: torch.Tensor, max_weight: float,
                      mix: torch.Tensor) -> torch.Tensor:
    """Per-head AWR weights (H, B) from the (reward, cost) advantages (2, B): each exponential
    exp(β_x·A_x) clipped at ``max_weight`` on its own, then mixed per head by ``head_mix``."""
    return mix @ torch.exp(betas[:, None] * advantage).clamp(max=max_weight)


# ------------------------------------------------------------------ actors

class _Trunk(nn.Sequential):
    """The heads' shared trunk: 2 hidden layers with ReLU."""

    def __init__(self, obs_dim: int, hidden: int) -> None:
        super().__init__(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())


class MultiHeadGaussianActor(nn.Module):
    """CAPS(IQL)'s actor: shared trunk, one linear head per policy giving a tanh-bounded mean, and
    one state-independent log-std vector per head, registered (the public code's were not).

    The H heads' linear maps are one Linear(hidden, H·|A|): the same function as H separate layers
    (and initialised alike: PyTorch's default init depends only on the fan-in), one matmul."""

    def __init__(self, obs_dim: int, act_dim: int, num_heads: int, hidden: int = 512, max_action: float = 1.0) -> None:
        super().__init__()
        self.num_heads, self.act_dim, self.max_action = num_heads, act_dim, max_action
        self.trunk = _Trunk(obs_dim, hidden)
        self.heads = nn.Linear(hidden, num_heads * act_dim)
        self.log_std = nn.Parameter(torch.zeros(num_heads, act_dim))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Every head's deterministic action (its mean), (H, B, |A|)."""
        out = self.heads(self.trunk(obs)).view(len(obs), self.num_heads, self.act_dim)
        return self.max_action * torch.tanh(out).transpose(0, 1)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log π_k(a|s) of the data actions under every head, (H, B). No tanh squashing of samples
        (IQL's policy), so data actions at ±max_action keep a finite likelihood."""
        mean = self(obs)
        std = self.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()[:, None, :]
        return torch.distributions.Normal(mean, std).log_prob(actions.unsqueeze(0)).sum(-1)


class MultiHeadSquashedGaussianActor(nn.Module):
    """CAPS(SAC+BC)'s actor: shared trunk, per head a mean and a state-dependent log-std (clamped to
    [−20, 2]); samples are tanh-squashed with the change-of-variables correction, as in SAC."""

    def __init__(self, obs_dim: int, act_dim: int, num_heads: int, hidden: int = 512, max_action: float = 1.0) -> None:
        super().__init__()
        self.num_heads, self.act_dim, self.max_action = num_heads, act_dim, max_action
        self.trunk = _Trunk(obs_dim, hidden)
        self.heads = nn.Linear(hidden, num_heads * 2 * act_dim)

    def _mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.heads(self.trunk(obs)).view(len(obs), self.num_heads, 2, self.act_dim).transpose(0, 1)
        return out[:, :, 0], out[:, :, 1].clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Every head's deterministic action tanh(mean), (H, B, |A|)."""
        return self.max_action * torch.tanh(self._mean_log_std(obs)[0])

    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised a_k ~ π_k(s) for every head, (H, B, |A|), and log π_k(a_k|s), (H, B)."""
        mean, log_std = self._mean_log_std(obs)
        std = log_std.exp()
        u = mean + std * on_device.normal(mean.shape, generator, mean.device)
        log_prob = torch.distributions.Normal(mean, std).log_prob(u).sum(-1)
        # log|d tanh(u)/du| = 2(log 2 − u − softplus(−2u)), the numerically stable form.
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return self.max_action * torch.tanh(u), log_prob


class Temperature(nn.Module):
    """SAC's learnable temperature α = exp(log α)."""

    def __init__(self, initial: float) -> None:
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(initial)))

    def forward(self) -> torch.Tensor:
        return self.log_alpha.exp()


# ------------------------------------------------------------------ configs

@dataclass
class CAPSConfig(BaseConfig):
    batch_size: int = doc("transitions per gradient step (CAPS 512)", 512)
    hidden: int = doc("width of the 2 hidden layers of every network (actor trunk, critics, values)", 512)
    num_heads: int = doc("policy heads H: head 0 reward-greedy, head H-1 cost-greedy, the rest mixed", 2)
    lr: float = doc("Adam learning rate of the actor, the critics and the value nets", 3e-4)
    actor_schedule: str = doc("actor LR: 'cosine' over total_steps (IQL's) or 'none'", "cosine")
    tau: float = doc("Polyak rate of the target critics", 0.005)
    expectile: float = doc("expectile of V_r and V_c (0.5 on MetaDrive in the paper)", 0.7)
    beta: float = doc("inverse temperature of the reward advantage weights exp(beta A_r)", 3.0)
    beta_cost: float = doc("inverse temperature of the cost advantage weights exp(beta_c A_c)", 3.0)
    max_weight: float = doc("advantage weights are clipped at this", 100.0)
    reward_scale: float = doc("rewards are multiplied by this in the backup (OSRL's 0.1)", 0.1)
    max_action: float = doc("action bound (the tasks' actions lie in [-1, 1])", 1.0)
    time_limits: str = doc("'bootstrap': timeouts bootstrap; 'terminal': OSRL's done = terminals | timeouts "
                           "(the per-step budget follows the same rule)", "bootstrap")
    clip_cost_at_zero: bool = doc("the switch tests max(C_k, 0) < b_t (the public CAPS(SAC+BC) code) instead of "
                                  "C_k < b_t (the paper, the public CAPS(IQL) code)", False)

    def validate(self) -> None:
        super().validate()
        check_time_limits(self.time_limits)
        if self.actor_schedule not in ACTOR_SCHEDULES:
            raise ValueError(f"actor_schedule = {self.actor_schedule!r} is not one of {', '.join(ACTOR_SCHEDULES)}")
        if self.num_heads < 2:
            raise ValueError(f"num_heads must be >= 2 (a reward and a cost head), got {self.num_heads}")
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")


@dataclass
class CAPSSACConfig(BaseConfig):
    batch_size: int = doc("transitions per gradient step (CAPS 512)", 512)
    hidden: int = doc("width of the 2 hidden layers of the actor trunk and every critic head", 512)
    num_heads: int = doc("policy heads H: head 0 reward-greedy, head H-1 cost-greedy, the rest mixed", 2)
    num_q: int = doc("heads per side of each double-Q critic (num_q = num_qc)", 2)
    actor_lr: float = doc("Adam learning rate of the actor", 1e-4)
    critic_lr: float = doc("Adam learning rate of the reward and cost critics", 1e-3)
    alpha_lr: float = doc("Adam learning rate of the temperature", 1e-4)
    alpha_init: float = doc("initial temperature alpha", 0.1)
    target_entropy: float = doc("entropy target of the temperature; 0 means -|A| (SAC's)", 0.0)
    bc_alpha: float = doc("TD3+BC's normaliser: the Q term is scaled by bc_alpha / mean|q_k|", 2.5)
    tau: float = doc("Polyak rate of the target critics", 0.005)
    reward_scale: float = doc("rewards are multiplied by this in the backup (OSRL's 0.1)", 0.1)
    max_action: float = doc("action bound (the tasks' actions lie in [-1, 1])", 1.0)
    time_limits: str = doc("'bootstrap': timeouts bootstrap; 'terminal': OSRL's done = terminals | timeouts "
                           "(the per-step budget follows the same rule)", "bootstrap")
    clip_cost_at_zero: bool = doc("the switch tests max(C_k, 0) < b_t, as the public CAPS(SAC+BC) code; False: "
                                  "C_k < b_t (the paper's F)", True)
    entropy_backup: str = doc("'public': both backups subtract alpha log pi(a'|s') outside gamma*m, as the public "
                              "capssac.py; 'soft_reward': SAC's soft backup, inside gamma*m of the reward backup "
                              "only", "public")

    def validate(self) -> None:
        super().validate()
        check_time_limits(self.time_limits)
        if self.entropy_backup not in ENTROPY_BACKUPS:
            raise ValueError(f"entropy_backup = {self.entropy_backup!r} is not one of {', '.join(ENTROPY_BACKUPS)}")
        for name in ("num_heads", "num_q"):  # widths: BaseConfig.validate
            if getattr(self, name) < (2 if name == "num_heads" else 1):
                raise ValueError(f"{name} must be >= {2 if name == 'num_heads' else 1}, got {getattr(self, name)}")
        if self.alpha_init <= 0:
            raise ValueError(f"alpha_init must be > 0, got {self.alpha_init}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")


def _adam(params, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, fused=True)  # one kernel per step, not one per tensor


# ------------------------------------------------------------------ the shared part: switching at test time

class _PolicySwitching(Algorithm):
    """What both variants share: no cost limit in training, the per-step switch in ``act``.

    ``self.critic`` is one ensemble whose heads are laid out (objective: reward | cost, head), the
    cost objective trained on −c; a subclass sets ``self.critic_heads`` (heads per objective)."""

    cost_limit_in_training = False
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")
    critic_heads: int

    def _objectives(self, q: torch.Tensor) -> torch.Tensor:
        """(2·M, ...) ensemble output -> (2, M, ...): reward heads, cost heads."""
        return q.view(2, self.critic_heads, *q.shape[1:])

    @torch.no_grad()
    def head_estimates(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """At one state (obs of shape (|S|,)): every head's action (H, |A|), Q_r(s, a_k) (min over the
        reward twins), and Ĉ_k = −min over the cost twins of Q_{−c}(s, a_k) (H,)."""
        actions, q_reward, cost = self.head_estimates_batch(obs.unsqueeze(0))
        return actions[0], q_reward[0], cost[0]

    @torch.no_grad()
    def head_estimates_batch(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``head_estimates`` at N states (x of shape (N, |S|)): actions (N, H, |A|), Q_r and Ĉ (N, H)."""
        n, h = x.shape[0], self.config.num_heads
        actions = self.actor(x).transpose(0, 1).reshape(n * h, -1)  # state-major: row i·H + k is (s_i, head k)
        q = self._objectives(self.critic.forward_repeated(x, actions, h)).amin(1).view(2, n, h)  # (2, N, H)
        return actions.view(n, h, -1), q[0], -q[1]

    def per_step_budget(self, budget: BudgetState) -> float:
        return per_step_budget(budget.remaining, budget.step, budget.episode_len, self.config.gamma,
                               self.config.time_limits)

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget: BudgetState | None = None) -> np.ndarray:
        # The switch reads a few numbers per state: it runs on the CPU whatever the networks' device.
        actions, q_reward, cost = (t.cpu() for t in self.head_estimates(on_device.states(obs, self.device)))
        b = math.inf if budget is None else self.per_step_budget(budget)
        k = select_head(q_reward, cost, b, self.config.clip_cost_at_zero)
        self.head_choices[k] += 1
        return actions[k].numpy()

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets: Sequence[BudgetState], rows=None) -> np.ndarray:
        """``act`` for N states at once: every head's action and estimates in one forward, the
        switch per row on that row's budget."""
        actions, q_reward, cost = (t.cpu() for t in self.head_estimates_batch(on_device.states(obs, self.device)))
        out = np.empty((len(actions), actions.shape[-1]), dtype=np.float32)
        for i, budget in enumerate(budgets):
            b = math.inf if budget is None else self.per_step_budget(budget)
            k = select_head(q_reward[i], cost[i], b, self.config.clip_cost_at_zero)
            self.head_choices[k] += 1
            out[i] = actions[i, k].numpy()
        return out

    def _init_switch(self) -> None:
        self.head_choices = [0] * self.config.num_heads  # evaluation steps per head, for the report

    def move_tensors(self, device: torch.device) -> None:
        self.mix = self.mix.to(device)

    def report(self) -> dict:
        total = sum(self.head_choices)
        return {"num_heads": self.config.num_heads, "time_limits": self.config.time_limits,
                "head_choices": list(self.head_choices),
                "head_fractions": [c / total for c in self.head_choices] if total else None}


# ------------------------------------------------------------------ CAPS(IQL)

class CAPS(_PolicySwitching):
    name = "caps"
    description = 'CAPS(IQL) (AAAI 2025): multi-head IQL actor trained once, switches heads on the budget left'
    Config = CAPSConfig
    critic_heads = 2  # twins per objective

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.actor = MultiHeadGaussianActor(ctx.obs_dim, ctx.act_dim, cfg.num_heads, cfg.hidden, cfg.max_action)
            # Reward twins and cost twins share their input: one ensemble of 4 heads, one forward.
            self.critic = CriticEnsemble(ctx.obs_dim, ctx.act_dim, 2 * self.critic_heads, cfg.hidden)
            self.values = ValueEnsemble(ctx.obs_dim, 2, cfg.hidden)  # V_r, V_c
        self.critic_target = frozen_copy(self.critic)
        self.actor_opt = _adam(self.actor.parameters(), cfg.lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.lr)
        self.value_opt = _adam(self.values.parameters(), cfg.lr)
        self.mix = head_mix(cfg.num_heads)
        self.betas = torch.tensor([cfg.beta, cfg.beta_cost])
        self._init_switch()
        return data

    def move_tensors(self, device: torch.device) -> None:
        super().move_tensors(device)
        self.betas = self.betas.to(device)

    def actor_lr(self, step: int) -> float:
        """IQL's cosine schedule over the training run (or constant)."""
        cfg = self.config
        if cfg.actor_schedule == "none":
            return cfg.lr
        return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, cfg.total_steps) / cfg.total_steps))

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        obs, actions = batch.obs, batch.actions
        not_done = batch.not_done(cfg.time_limits)
        signals = torch.stack([cfg.reward_scale * batch.rewards, -batch.costs])  # the objectives: r, −c (2, B)

        # 1. V_r, V_c: expectile regression on the target twins' min, Q̄_x(s, a) − V_x(s).
        with torch.no_grad():
            q_target = self._objectives(self.critic_target(obs, actions)).amin(1)  # (2, B)
        v = self.values(obs)
        diff = q_target - v
        value_loss = expectile_loss(diff, cfg.expectile).sum()
        self.value_opt.zero_grad(set_to_none=True)
        value_loss.backward()
        self.value_opt.step()

        # 2. Q_r, Q_{−c}: TD to signal + γ·m·V(s'), with the value nets just updated (IQL's order).
        with torch.no_grad():
            targets = signals + cfg.gamma * not_done * self.values(batch.next_obs)
        q = self._objectives(self.critic(obs, actions))  # (2, 2, B)
        critic_loss = (q - targets[:, None, :]).pow(2).mean(-1).sum()  # the sum of the 4 heads' MSEs
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # 3. Heads: advantage-weighted regression. A_x = Q̄_x − V_x from step 1 (before V moved), each
        # exponential clipped on its own, then mixed per head: w_k = mix_k · (w_r, w_c).
        advantage = diff.detach()
        head_weights = advantage_weights(advantage, self.betas, cfg.max_weight, self.mix)  # (H, B)
        actor_loss = -(head_weights * self.actor.log_prob(obs, actions)).mean()  # over heads and batch
        for group in self.actor_opt.param_groups:
            group["lr"] = self.actor_lr(self.steps_done)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        # 4. Target critics.
        soft_update_([self.critic_target], [self.critic], cfg.tau)
        self.steps_done += 1
        return self.check_finite(value_loss=value_loss.detach(), critic_loss=critic_loss.detach(),
                                 actor_loss=actor_loss.detach(), reward_advantage=advantage[0].mean(),
                                 cost_advantage=advantage[1].mean())

    def modules(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target,
                "values": self.values, "actor_opt": self.actor_opt, "critic_opt": self.critic_opt,
                "value_opt": self.value_opt}


# ------------------------------------------------------------------ CAPS(SAC+BC)

class CAPSSAC(_PolicySwitching):
    name = "caps_sac"
    description = 'CAPS(SAC+BC) (AAAI 2025): multi-head SAC+BC actor trained once, switches heads on the budget left'
    Config = CAPSSACConfig

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        self.critic_heads = 2 * cfg.num_q  # two sides of num_q heads per objective (OSRL's EnsembleDoubleQCritic)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.actor = MultiHeadSquashedGaussianActor(ctx.obs_dim, ctx.act_dim, cfg.num_heads, cfg.hidden,
                                                        cfg.max_action)
            self.critic = CriticEnsemble(ctx.obs_dim, ctx.act_dim, 2 * self.critic_heads, cfg.hidden)
        self.critic_target = frozen_copy(self.critic)
        self.temperature = Temperature(cfg.alpha_init)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.alpha_opt = _adam(self.temperature.parameters(), cfg.alpha_lr)
        self.target_entropy = cfg.target_entropy or -float(ctx.act_dim)
        self.mix = head_mix(cfg.num_heads)
        self._init_switch()
        return data

    def _q_at_heads(self, critic: CriticEnsemble, obs: torch.Tensor, head_actions: torch.Tensor) -> torch.Tensor:
        """(2, H, B): each objective's min over its heads at every head's action (H, B, |A|)."""
        h, b, _ = head_actions.shape
        rows = head_actions.transpose(0, 1).reshape(b * h, -1)  # state-major, as forward_repeated wants
        q = critic.forward_repeated(obs, rows, h).view(-1, b, h)
        return self._objectives(q).amin(1).transpose(1, 2)

    @torch.no_grad()
    def critic_targets(self, batch: Batch, not_done: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """(2, H, B): the reward and cost (−c) backups at every head's next action a'_k ~ π_k(s').
        ``entropy_backup = "public"``: y = x + γ·m·min Q̄(s', a'_k) − α·log π_k(a'_k|s') for both, as
        the public capssac.py (the cost critic's entropy bonus shifts Ĉ_k by about α·E[log π]/(1 − γ));
        ``"soft_reward"``: SAC's soft backup x + γ·m·(min Q̄ − α·log π) for the reward, none for −c."""
        cfg = self.config
        next_actions, next_log_prob = self.actor.sample(batch.next_obs, self.generator)  # (H, B, |A|), (H, B)
        q_next = self._q_at_heads(self.critic_target, batch.next_obs, next_actions)  # (2, H, B)
        signals = torch.stack([cfg.reward_scale * batch.rewards, -batch.costs])  # (2, B)
        if cfg.entropy_backup == "public":
            return signals[:, None, :] + cfg.gamma * not_done * q_next - alpha * next_log_prob
        y_reward = signals[0] + cfg.gamma * not_done * (q_next[0] - alpha * next_log_prob)
        y_cost = signals[1] + cfg.gamma * not_done * q_next[1]
        return torch.stack([y_reward, y_cost])

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, gen = self.config, self.generator
        obs, actions = batch.obs, batch.actions
        not_done = batch.not_done(cfg.time_limits)
        alpha = self.temperature().detach()

        # 1. Critics: one backup per head's next action; each critic head regresses on all H of them.
        targets = self.critic_targets(batch, not_done, alpha)  # (2, H, B)
        q = self._objectives(self.critic(obs, actions))  # (2, M, B)
        per_head = (q[:, :, None, :] - targets[:, None, :, :]).pow(2).mean(-1)  # (2, M, H)
        critic_loss = per_head.mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # 2. Actor: per head SAC + TD3+BC-normalised mixed Q + BC, summed over heads; critics frozen.
        set_requires_grad(self.critic, False)
        pi, log_prob = self.actor.sample(obs, gen)
        q_pi = self._q_at_heads(self.critic, obs, pi)  # (2, H, B)
        q_mixed = self.mix[:, 0, None] * q_pi[0] + self.mix[:, 1, None] * q_pi[1]  # (H, B)
        scale = cfg.bc_alpha / q_mixed.abs().mean(-1).detach().clamp(min=1e-6)  # (H,)
        bc = (pi - actions.unsqueeze(0)).pow(2).mean((1, 2))  # (H,): MSE(a_k, a) per head
        actor_loss = (alpha * log_prob.mean(-1) - scale * q_mixed.mean(-1) + bc).sum()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        set_requires_grad(self.critic, True)

        # 3. Temperature: SAC's loss, towards the target entropy, over every head's samples.
        alpha_loss = -(self.temperature.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        # 4. Target critics.
        soft_update_([self.critic_target], [self.critic], cfg.tau)
        self.steps_done += 1
        return self.check_finite(critic_loss=critic_loss.detach(), actor_loss=actor_loss.detach(),
                                 alpha_loss=alpha_loss.detach(), alpha=alpha, entropy=-log_prob.detach().mean())

    def modules(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target,
                "temperature": self.temperature, "actor_opt": self.actor_opt, "critic_opt": self.critic_opt,
                "alpha_opt": self.alpha_opt}

    def report(self) -> dict:
        return {**super().report(), "final_alpha": float(self.temperature().detach())}
