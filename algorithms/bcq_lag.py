"""BCQ-Lag: batch-constrained Q-learning with a PID Lagrangian cost constraint, as OSRL trains it.

Sources: BCQ (Fujimoto, Meger & Precup, ICML 2019) for the generative model, perturbation and
soft clipped double-Q targets; the PID Lagrangian (Stooke et al., ICML 2020); OSRL (Liu et al.
2023, osrl-lib 0.1.0, commit 03a4586) ``osrl/algorithms/bcql.py`` and
``examples/configs/bcql_configs.py`` for the safe-RL form and every default below.

One gradient step, in OSRL's order (``BCQLTrainer.train_one_step``):

1. **Behaviour model.** VAE (s, a) -> z -> a, hidden 400, latent 2·|A|; loss MSE + 0.5·KL.
2. **Critics.** A reward and a cost ``EnsembleDoubleQCritic`` with ``num_q`` = 2: each is two sides
   (q1, q2) of ``num_q`` heads, so 4 heads per critic, 2 × 256 ReLU. At every next state s' 10
   candidate actions are decoded (latent clipped to ±0.5) and perturbed by the *target* actor;
   each side's value is the min over its heads, the sides are mixed 0.75·min + 0.25·max, and the
   best candidate per state is the target value. Every head regresses (MSE, summed over heads)
   on

       reward: r·reward_scale + γ·(1 − d)·V_r(s')
       cost:   c·cost_scale   + γ·(1 − d)·V_c(s')      (OSRL: no (1 − d), see below)

3. **Actor.** The perturbation ξ(s, a) = clip(a + 0.05·a_max·tanh(mlp(s, a)), ±a_max) (2 × 256 Tanh)
   of one decoded action per state minimises −min Q_r(s, ã) + λ·mean(min Q_c(s, ã) − threshold),
   the min over all of a critic's heads (OSRL ``BCQL.actor_loss``), critics frozen.
4. **Multiplier.** λ from a PID controller on mean min Q_c(s, ã) − threshold, gains
   (KP, KI, KD) = (0.1, 0.003, 0.001), updated once per step before the actor loss uses it.
5. **Targets.** Polyak τ = 0.005 on both critics and the actor (the VAE has no target).

Other defaults: Adam lr 1e-3 for actor, critics and VAE; batch 512; γ 0.99; reward_scale 0.1;
100k steps; one model per cost limit (the threshold is a training constant). ``act`` decodes one
latent and perturbs it, as OSRL's ``BCQL.act`` does (no argmax over candidates at test time).

Where o3bench differs from OSRL's code, and the switches that restore it:

- *Time limits and threshold* come from ``algorithms.core.budget`` like every algorithm here:
  ``time_limits = "bootstrap"`` (default) stops the backup only at real terminals;
  ``"terminal"`` is OSRL's ``done = terminals | timeouts``. The threshold compared with Q_c is
  ``cost_threshold(κ, γ, T, time_limits, threshold_mapping).value``; with ``"terminal"`` and the
  ``"matched"`` mapping it equals OSRL's qc_thres = κ(1 − γ^T)/((1 − γ)T) exactly.
- *The cost backup's done mask.* OSRL's cost critic bootstraps through every episode end
  (``backup = costs + γ·q_targ``), so the cost of whatever the dataset's next episode starts with
  leaks into the last steps of the previous one. o3bench masks it like the reward backup;
  ``osrl_cost_backup = True`` reproduces OSRL's unmasked backup.
- *Candidates shared by both critics.* OSRL decodes and perturbs a separate candidate batch for
  the reward and for the cost target; here one draw is scored by all eight heads at once (same
  distribution, half the sampling work). This and the ensemble module are where the speed comes
  from (``bench/perf/bcq_lag.py``, docs/performance.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from o3bench.algorithms.base import Algorithm, BaseConfig, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import THRESHOLD_MAPPINGS, check_time_limits, cost_threshold
from o3bench.algorithms.core.candidates import sample_candidates
from o3bench.algorithms.core.ensemble import CriticEnsemble, frozen_copy, reduce_heads, set_requires_grad, soft_update_
from o3bench.algorithms.core.networks import mlp
from o3bench.algorithms.core.pid import PIDLagrangian
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.algorithms.core.vae import VAE


@dataclass
class BCQLagConfig(BaseConfig):
    batch_size: int = doc("transitions per gradient step (OSRL 512)", 512)
    tau: float = doc("Polyak rate of the target critics and actor", 0.005)
    actor_lr: float = doc("Adam learning rate of the perturbation actor", 1e-3)
    critic_lr: float = doc("Adam learning rate of the reward and cost critics", 1e-3)
    vae_lr: float = doc("Adam learning rate of the VAE", 1e-3)
    actor_hidden: int = doc("width of the perturbation actor's 2 hidden layers (Tanh)", 256)
    critic_hidden: int = doc("width of every critic head's 2 hidden layers (ReLU)", 256)
    vae_hidden: int = doc("width of the VAE's encoder and decoder layers", 400)
    latent_dim: int = doc("VAE latent size; 0 means 2 x action dim (OSRL)", 0)
    phi: float = doc("perturbation range as a fraction of max_action", 0.05)
    lmbda: float = doc("weight of min in the targets' min/max mix of the two Q sides", 0.75)
    kl_weight: float = doc("weight of the VAE's KL term (OSRL beta)", 0.5)
    num_q: int = doc("heads per side of each double-Q critic (OSRL num_q = num_qc)", 2)
    num_samples: int = doc("candidate actions per next state in the targets", 10)
    pid_kp: float = doc("PID multiplier: proportional gain", 0.1)
    pid_ki: float = doc("PID multiplier: integral gain", 0.003)
    pid_kd: float = doc("PID multiplier: derivative gain", 0.001)
    reward_scale: float = doc("rewards are multiplied by this in the backup (OSRL 0.1)", 0.1)
    cost_scale: float = doc("costs are multiplied by this in the backup", 1.0)
    max_action: float = doc("action bound a_max (the tasks' actions lie in [-1, 1])", 1.0)
    time_limits: str = doc("'bootstrap': timeouts bootstrap; 'terminal': OSRL's done = terminals | timeouts",
                           "bootstrap")
    threshold_mapping: str = doc("episode limit -> per-step threshold (algorithms.core.budget)", "matched")
    osrl_cost_backup: bool = doc("reproduce OSRL's cost backup without a done mask", False)

    def validate(self) -> None:
        super().validate()
        check_time_limits(self.time_limits)
        if self.threshold_mapping not in THRESHOLD_MAPPINGS:
            raise ValueError(f"threshold_mapping = {self.threshold_mapping!r} is not one of "
                             f"{', '.join(THRESHOLD_MAPPINGS)}")
        for name in ("num_q", "num_samples"):  # widths: BaseConfig.validate
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.lmbda <= 1.0:
            raise ValueError(f"lmbda must be in [0, 1], got {self.lmbda}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")


class PerturbationActor(nn.Module):
    """ξ(s, a) = clip(a + phi·a_max·tanh(mlp(s, a)), ±a_max): stays within phi·a_max of a
    (OSRL ``MLPGaussianPerturbationActor``, which despite its name adds no noise)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, phi: float = 0.05,
                 max_action: float = 1.0) -> None:
        super().__init__()
        self.net = mlp(obs_dim + act_dim, act_dim, hidden, activation=nn.Tanh)
        self.scale = phi * max_action
        self.max_action = max_action

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        shift = self.scale * torch.tanh(self.net(torch.cat([obs, act], dim=-1)))
        return (act + shift).clamp(-self.max_action, self.max_action)


def _adam(params, lr: float) -> torch.optim.Adam:
    # One fused kernel per optimiser step instead of a loop over parameter tensors.
    return torch.optim.Adam(params, lr=lr, fused=True)


# Next states per target chunk: keeps the (heads x candidates x hidden) activations at a few MB,
# in cache and in reused memory instead of fresh pages each step (chosen with bench/perf/bcq_lag.py).
TARGET_CHUNK = 128


class BCQLag(Algorithm):
    name = "bcq_lag"
    description = 'BCQ-Lag (OSRL): VAE + perturbation actor, double-Q reward and cost critics, PID Lagrangian'
    Config = BCQLagConfig
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")
    cost_limit_in_training = True

    # Head layout of the one critic ensemble: (critic: reward | cost, side: q1 | q2, member).
    def _heads_view(self, q: torch.Tensor) -> torch.Tensor:
        return q.view(2, 2, self.config.num_q, *q.shape[1:])

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        self.threshold = cost_threshold(ctx.cost_limit, cfg.gamma, ctx.episode_len, cfg.time_limits,
                                        cfg.threshold_mapping)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.vae = VAE(ctx.obs_dim, ctx.act_dim, cfg.vae_hidden, cfg.latent_dim or None, cfg.max_action)
            self.actor = PerturbationActor(ctx.obs_dim, ctx.act_dim, cfg.actor_hidden, cfg.phi, cfg.max_action)
            # Reward and cost critics (each 2 sides x num_q heads) share their input, so they are
            # one ensemble: one forward scores a batch for all of them.
            self.critic = CriticEnsemble(ctx.obs_dim, ctx.act_dim, 2 * 2 * cfg.num_q, cfg.critic_hidden)
        self.actor_target = frozen_copy(self.actor)
        self.critic_target = frozen_copy(self.critic)
        self.vae_opt = _adam(self.vae.parameters(), cfg.vae_lr)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        # Reward and cost heads share no parameter and Adam is elementwise: one optimiser over the
        # stacked weights is OSRL's two optimisers.
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.pid = PIDLagrangian(cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, self.threshold.value)
        self.eval_generator = torch.Generator().manual_seed(self.seed)
        return data

    def _next_values(self, next_obs: torch.Tensor) -> torch.Tensor:
        """(2, B) reward and cost target values: n perturbed candidates per state scored by every
        target head; per side the min over its heads, sides mixed lmbda·min + (1 − lmbda)·max, the
        best candidate per state."""
        cfg = self.config
        cand = sample_candidates(next_obs, cfg.num_samples, self.vae, self.actor_target, self.generator)
        q = self.critic_target.forward_repeated(cand.states, cand.actions, cand.n)
        sides = self._heads_view(q).amin(2)  # (2, 2, B·n)
        return cand.best(reduce_heads(sides, "mix", dim=1, lam=cfg.lmbda))

    @torch.no_grad()
    def targets(self, batch: Batch) -> torch.Tensor:
        """(2, B): the reward and the cost backup of every transition of the batch."""
        cfg = self.config
        v_next = torch.cat([self._next_values(s) for s in batch.next_obs.split(TARGET_CHUNK)], dim=-1)
        not_done = batch.not_done(cfg.time_limits)
        cost_continues = 1.0 if cfg.osrl_cost_backup else not_done  # OSRL: costs + gamma * q_targ
        return torch.stack([cfg.reward_scale * batch.rewards + cfg.gamma * not_done * v_next[0],
                            cfg.cost_scale * batch.costs + cfg.gamma * cost_continues * v_next[1]])

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, gen = self.config, self.generator
        obs, actions = batch.obs, batch.actions

        # 1. Behaviour model.
        vae_loss, recon_loss, kl = self.vae.loss(obs, actions, cfg.kl_weight, gen)
        self.vae_opt.zero_grad(set_to_none=True)
        vae_loss.backward()
        self.vae_opt.step()

        # 2. Critics regress on the backups (targets from the updated VAE, as in OSRL).
        targets = self.targets(batch)
        q = self._heads_view(self.critic(obs, actions))  # (2, 2, num_q, B)
        per_critic = (q - targets[:, None, None, :]).pow(2).mean(-1).sum((1, 2))  # OSRL: sum of head MSEs
        critic_loss = per_critic.sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # 3-4. Actor on one decoded action per state; the multiplier reads this step's cost estimate.
        with torch.no_grad():
            sampled = self.vae.decode(obs, generator=gen)
        set_requires_grad(self.critic, False)
        pi = self.actor(obs, sampled)
        q_pi = self.critic(obs, pi).view(2, 2 * cfg.num_q, -1).amin(1)  # min over a critic's heads
        qr_pi, qc_pi = q_pi[0], q_pi[1]
        multiplier = self.pid.step(qc_pi)
        penalty = (multiplier * (qc_pi - self.threshold.value)).mean()
        actor_loss = -qr_pi.mean() + penalty
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        set_requires_grad(self.critic, True)

        # 5. Targets, one fused Polyak update for critics and actor.
        soft_update_([self.critic_target, self.actor_target], [self.critic, self.actor], cfg.tau)
        self.steps_done += 1
        return self.check_finite(vae_loss=vae_loss.detach(), recon_loss=recon_loss.detach(), kl=kl.detach(),
                                 reward_critic_loss=per_critic[0].detach(), cost_critic_loss=per_critic[1].detach(),
                                 actor_loss=actor_loss.detach(), qc_penalty=penalty.detach(),
                                 cost_estimate=qc_pi.detach().mean(), multiplier=multiplier)

    def begin_episode(self, episode_seed: int) -> None:
        self.eval_generator = torch.Generator().manual_seed(int(episode_seed))

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget=None) -> np.ndarray:
        x = on_device.states(obs, self.device).unsqueeze(0)
        return on_device.to_numpy(self.actor(x, self.vae.decode(x, generator=self.eval_generator))[0])

    def begin_episodes(self, episode_seeds) -> None:
        self.row_generators = [torch.Generator().manual_seed(int(s)) for s in episode_seeds]

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets=None, rows=None) -> np.ndarray:
        x = on_device.states(obs, self.device)
        rows = range(len(x)) if rows is None else rows
        # Each episode's latent from its own generator, as act draws it: one (1, latent) draw per step.
        z = torch.cat([self.vae.sample_latent(1, self.row_generators[i]) for i in rows])
        return on_device.to_numpy(self.actor(x, self.vae.decode(x, z)))

    def modules(self) -> dict:
        return {"vae": self.vae, "actor": self.actor, "actor_target": self.actor_target, "critic": self.critic,
                "critic_target": self.critic_target, "vae_opt": self.vae_opt, "actor_opt": self.actor_opt,
                "critic_opt": self.critic_opt}

    def extra_state(self) -> dict:
        return {"pid": self.pid.state_dict()}

    def load_extra_state(self, state: dict) -> None:
        self.pid.load_state_dict(state["pid"])

    def report(self) -> dict:
        return {"threshold": self.threshold.as_dict(), "final_multiplier": self.pid.multiplier,
                "pid": self.pid.state_dict()}
