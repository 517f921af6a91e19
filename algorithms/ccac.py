"""CCAC: the constraint-conditioned actor-critic, one model for every cost limit.

Source: Guo, Zhou, Wang & Li, "Constraint-Conditioned Actor-Critic for Offline Safe Reinforcement
Learning" (ICLR 2025), and its code (github.com/BU-DEPEND-Lab/CCAC, a modified OSRL:
``osrl/algorithms/ccac.py``, ``osrl/common/net.py``, ``examples/configs/ccac_configs.py``); facts in
``reference/algorithms.md`` §5. Every default below is OSRL's unless said otherwise.

**The budget is an input.** Training relabels each transition in hindsight with κ_t, the
undiscounted cost still to come in its own logged episode (Σ_{t' ≥ t} c_t', γ = 1), and κ_{t+1} =
κ_t − c_t; the actor, both critics, the CVAE, the classifier and the multipliers all read κ. At test
time the actor reads the remaining budget κ_t = max(0, κ − C_{<t}) from the harness's
``BudgetState``, so one model serves every cost limit (``cost_limit_in_training = False``).

One gradient step after the warm-up, in OSRL's order (``CCACTrainer.train_one_step_cvae``):

1. **CVAE** over (s, a | κ), encoder and decoder 2 × 512, latent 64: ‖dec(z, κ) − (s, a)‖² + 0.5·KL.
2. **Classifier** h(s, a | κ) (2 × 512, sigmoid): BCE on the real and the reconstructed (s, a),
   label 1 ("over budget") where the sample's κ_i exceeds the reference κ fed with it.
3. **Critics.** Reward and cost ensembles of 4 heads each on (s, κ, a), 2 × 256 ReLU, softplus
   outputs; each side's prediction is the min over its heads. Every head regresses (MSE, summed over
   heads) on r·reward_scale + γ(1 − d)·Q̄_r(s', κ', a') and c + γ(1 − d)·Q̄_c(s', κ', a'), a' ~ π(s', κ')
   from the *current* actor (OSRL keeps an actor copy but never reads it). The cost critic adds the
   OOD term: decode (s̃, ã) at κ from z ~ N(0, I) clipped to ±1, keep those with h(s̃, ã | κ) > 0.5
   and add −λ1(κ)·(Q_c(s̃, κ, ã) − κ) (λ1 detached), which pushes Q_c up on state-actions the
   classifier flags as over budget.
4. **Actor** (squashed Gaussian on (s, κ), 2 × 256, critics frozen): −Q_r(s, κ, π) + λ3(κ)(Q_c(s, κ, π) − κ),
   no behaviour-cloning term.
5. **Multipliers** λ1(κ), λ3(κ): 1 → 512 → 512 → 1 nets of log λ clamped to [−20, 5]; λ1 minimises
   λ1·(Q_c^ood − κ) (rises while the OOD estimate is below κ), λ3 minimises −λ3·(Q_c^π − κ) (rises
   while the policy's estimate is above κ), each plus 0.01·‖θ‖².
6. **Targets**: Polyak τ = 0.005 on both critics.

Before those joint steps, a warm-up trains the CVAE and the classifier alone (OSRL's
``train_ccac.py``: ``update_steps`` warm-up steps, then as many joint ones; 200k + 200k, CarRun
100k + 100k, DroneCircle 300k + 300k). Here that split is ``warmup_fraction`` of ``total_steps``
(0.5 of 400k by default, 200k on CarRun, 600k on DroneCircle: ``CCAC.task_defaults``), so a
suite that shortens the run keeps the proportion.

Learning rates: actor and multipliers 1e-4, critics 1e-3, CVAE and classifier 1e-3; batch 512
(1024 on CarRun); γ 0.99; reward_scale 0.1 (0.01 on SwimmerVelocity).

Where o3bench departs from OSRL's code, and the switch that restores it:

- *Checkpoint.* OSRL keeps a "best" model chosen on evaluation episodes (lowest cost, then reward);
  o3bench deploys the last iterate, as for every algorithm (no switch: selection on evaluation
  episodes is not a protocol o3bench runs).
- *Discounted Q_c against an undiscounted budget.* OSRL compares the discounted Q_c (γ 0.99) with
  the undiscounted κ. ``qc_budget = "undiscounted"`` (default) keeps that comparison (OSRL's
  published behaviour together with ``time_limits = "terminal"``: its Q_c stops at timeouts);
  ``"matched"`` compares Q_c with the threshold value ``algorithms.core.budget.cost_threshold``
  assigns κ under this run's ``time_limits`` and ``threshold_mapping`` (linear in κ: κ·(1 − γ^T)/
  ((1 − γ)T) under ``"terminal"``, κ/((1 − γ)T) under ``"bootstrap"``), so "Q_c below the
  threshold" reads "episode cost below κ" as for the other algorithms. Both the OOD term, the actor
  and both multipliers use the chosen threshold. (κ_t mid-episode still meets the whole-episode
  factor: the networks do not see t.)
- *The classifier's reference κ.* OSRL compares every sample with one reference, the batch's
  first κ, so each step teaches h at a single κ. ``classifier_reference = "per_sample"`` (default)
  gives each row its own reference, the κ of a randomly permuted row of the same batch: the same
  objective in expectation (the reference is still a draw from the batch's κ), a step now sees 512
  reference values instead of one. ``"first"`` is OSRL's.
- *Time limits* follow ``algorithms.core.budget`` like every algorithm here: ``"bootstrap"``
  (default) stops both backups only at real terminals, ``"terminal"`` is OSRL's
  ``done = terminals | timeouts`` (OSRL's CCAC masks the cost backup too).
- *Budget inputs are normalised.* OSRL feeds raw κ (tens to hundreds) into every network. Here the
  networks read κ / ``kappa_scale``, with the scale 0 → the largest hindsight κ in the data (at
  least 1), so the data's budgets lie in [0, 1] and a test budget above every logged episode cost
  reads > 1; ``kappa_scale = 1`` is OSRL's raw input. The comparisons Q_c − κ use κ in cost units.
- *One draw for both targets, one optimiser per group.* OSRL samples a' separately for the reward
  and the cost target (same distribution; here one draw serves both) and steps two critic
  optimisers (here one Adam over the stacked heads: elementwise, so the same). It steps its one
  multiplier Adam (both nets) twice per step, once per loss; here once, on the summed λ1 and λ3
  losses (``multiplier_steps = "joint"``). Not the same: under OSRL's torch 1.13 ``zero_grad()``
  leaves zeros, so each OSRL step also moves the other net by its momentum (about 1.4× the pace
  early on); ``multiplier_steps = "osrl"`` takes OSRL's two steps (docs/algorithms/ccac.md).
- *The clamp on log λ* is OSRL's ``.data.clamp_``: the value is clamped, the gradient passes as if
  it were not (a straight-through clamp), so a saturated multiplier can still come back.
- *The OOD term's mean* is over the flagged samples, as in OSRL; with none flagged the term and
  λ1's loss are 0 (OSRL skips them; the L2 on the λ1 net still applies here).
- The CVAE's decoded samples are clamped to the data's per-coordinate range; its reconstruction
  loss is taken before the clamp so no coordinate loses its gradient at the range's edge.
- ``act`` is deterministic, tanh(μ), as OSRL's evaluation calls it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from o3bench.algorithms.base import Algorithm, BaseConfig, BudgetState, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import THRESHOLD_MAPPINGS, TIME_LIMITS, cost_threshold
from o3bench.algorithms.core.ensemble import CriticEnsemble, frozen_copy, set_requires_grad, soft_update_
from o3bench.algorithms.core.networks import SquashedGaussianActor, mlp
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.algorithms.core.vae import CVAE

QC_BUDGETS = ("undiscounted", "matched")
CLASSIFIER_REFERENCES = ("per_sample", "first")
MULTIPLIER_STEPS = ("joint", "osrl")


@dataclass
class CCACConfig(BaseConfig):
    total_steps: int = doc("gradient steps of the whole run, warm-up included (OSRL 200k + 200k; "
                           "CarRun 200k, DroneCircle 600k: task_defaults)", 400_000)
    warmup_fraction: float = doc("share of total_steps that trains only the CVAE and the classifier (OSRL 0.5)", 0.5)
    batch_size: int = doc("transitions per gradient step (OSRL 512; 1024 on CarRun: task_defaults)", 512)
    tau: float = doc("Polyak rate of the target critics", 0.005)
    actor_lr: float = doc("Adam learning rate of the actor", 1e-4)
    multiplier_lr: float = doc("Adam learning rate of the multiplier nets lambda1, lambda3 (OSRL: the actor's)", 1e-4)
    critic_lr: float = doc("Adam learning rate of the reward and cost critics", 1e-3)
    cvae_lr: float = doc("Adam learning rate of the CVAE", 1e-3)
    classifier_lr: float = doc("Adam learning rate of the OOD classifier (OSRL: the CVAE's)", 1e-3)
    actor_hidden: int = doc("width of the actor's 2 hidden layers", 256)
    critic_hidden: int = doc("width of every critic head's 2 hidden layers", 256)
    num_q: int = doc("heads of each critic ensemble (reward and cost alike)", 4)
    cvae_hidden: int = doc("width of the CVAE's encoder and decoder layers", 512)
    latent_dim: int = doc("CVAE latent size", 64)
    kl_weight: float = doc("weight of the CVAE's KL term", 0.5)
    latent_clip: float = doc("latents of the OOD samples are N(0, I) clipped to +-latent_clip", 1.0)
    classifier_hidden: int = doc("width of the classifier's 2 hidden layers", 512)
    ood_threshold: float = doc("a decoded sample is out of distribution where h > ood_threshold", 0.5)
    ood_weight: float = doc("weight of the cost critic's OOD term (1: CCAC; 0: the ablation without it)", 1.0)
    multiplier_hidden: int = doc("width of the multiplier nets' 2 hidden layers", 512)
    log_multiplier_max: float = doc("upper clamp of log lambda (OSRL max_lag)", 5.0)
    log_multiplier_min: float = doc("lower clamp of log lambda", -20.0)
    multiplier_l2: float = doc("L2 weight on the multiplier nets' parameters", 0.01)
    reward_scale: float = doc("rewards are multiplied by this in the backup (OSRL 0.1; 0.01 on SwimmerVelocity: "
                              "task_defaults)", 0.1)
    cost_scale: float = doc("costs (and budgets) are multiplied by this in the backup", 1.0)
    max_action: float = doc("action bound a_max (the tasks' actions lie in [-1, 1])", 1.0)
    kappa_scale: float = doc("networks read kappa / kappa_scale; 0: the data's largest cost-to-go; 1: raw (OSRL)",
                             0.0)
    qc_budget: str = doc("'undiscounted': Q_c vs kappa (OSRL); 'matched': Q_c vs the budget module's threshold value",
                         "undiscounted")
    classifier_reference: str = doc("'per_sample': each row a random reference kappa; 'first': OSRL's batch[0]",
                                    "per_sample")
    time_limits: str = doc("'bootstrap': timeouts bootstrap; 'terminal': OSRL's done = terminals | timeouts",
                           "bootstrap")
    threshold_mapping: str = doc("episode limit -> per-step threshold for qc_budget = 'matched'", "matched")
    multiplier_steps: str = doc("'joint': one Adam step on the lambda1 + lambda3 losses; 'osrl': OSRL's two steps "
                                "of the one Adam, after the cost critic and after the actor, each moving both nets",
                                "joint")

    def validate(self) -> None:
        super().validate()
        for name, allowed in (("time_limits", TIME_LIMITS), ("threshold_mapping", THRESHOLD_MAPPINGS),
                              ("qc_budget", QC_BUDGETS), ("classifier_reference", CLASSIFIER_REFERENCES),
                              ("multiplier_steps", MULTIPLIER_STEPS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} = {getattr(self, name)!r} is not one of {', '.join(allowed)}")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise ValueError(f"warmup_fraction must be in [0, 1), got {self.warmup_fraction}")
        for name in ("num_q", "actor_hidden", "critic_hidden", "cvae_hidden", "latent_dim", "classifier_hidden",
                     "multiplier_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if self.kappa_scale < 0:
            raise ValueError(f"kappa_scale must be >= 0 (0: from the data), got {self.kappa_scale}")
        if self.log_multiplier_min >= self.log_multiplier_max:
            raise ValueError("log_multiplier_min must be below log_multiplier_max")

    @property
    def warmup_steps(self) -> int:
        return int(round(self.warmup_fraction * self.total_steps))


def _adam(params, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, fused=True)


def _straight_through_clamp(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """The clamped value with the unclamped gradient (OSRL's ``log_lmbda.data.clamp_``)."""
    return x + (x.clamp(lo, hi) - x).detach()


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


class CCAC(Algorithm):
    name = "ccac"
    description = ("CCAC (ICLR 2025): actor, critics, CVAE and OOD classifier conditioned on the remaining budget; "
                   "one model for every limit")
    Config = CCACConfig
    # OSRL's ccac_configs.py (the CCAC repository's copy): CarRun 100k + 100k steps at batch 1024,
    # DroneCircle 300k + 300k, SwimmerVelocity reward_scale 0.01; every other task the defaults.
    task_defaults = {"CarRun": {"total_steps": 200_000, "batch_size": 1024},
                     "DroneCircle": {"total_steps": 600_000},
                     "SwimmerVelocity": {"reward_scale": 0.01}}
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")
    cost_limit_in_training = False

    KAPPA, NEXT_KAPPA = "kappa", "next_kappa"

    # ------------------------------------------------------------------ data and networks

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        kappa = data.cost_to_go()
        next_kappa = np.maximum(kappa - data.costs.numpy().astype(np.float64), 0.0)
        self.kappa_scale = float(cfg.kappa_scale) if cfg.kappa_scale > 0 else max(1.0, float(kappa.max()))
        # Q_c is compared with factor·κ: 1 (OSRL), or the budget module's threshold value per unit κ.
        self.qc_factor = cfg.cost_scale * (1.0 if cfg.qc_budget == "undiscounted" else
                                           cost_threshold(1.0, cfg.gamma, ctx.episode_len, cfg.time_limits,
                                                          cfg.threshold_mapping).value)
        sa = torch.cat([data.obs, data.actions], dim=-1)
        o, a = ctx.obs_dim, ctx.act_dim
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            self.actor = SquashedGaussianActor(o + 1, a, cfg.actor_hidden, 2, cfg.max_action)
            # Reward heads [0, num_q), cost heads [num_q, 2 num_q): one module, one forward for both.
            self.critic = CriticEnsemble(o + 1, a, 2 * cfg.num_q, cfg.critic_hidden, output_activation=nn.Softplus)
            self.cvae = CVAE(o + a, 1, cfg.cvae_hidden, cfg.latent_dim, sa.amin(0), sa.amax(0), cfg.latent_clip)
            self.classifier = mlp(o + a + 1, 1, cfg.classifier_hidden, 2)  # logits; h = sigmoid
            # λ1 (head 0) and λ3 (head 1) of κ: two 1 -> 512 -> 512 -> 1 nets stacked.
            self.multipliers = CriticEnsemble(1, 0, 2, cfg.multiplier_hidden)
        self.critic_target = frozen_copy(self.critic)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.cvae_opt = _adam(self.cvae.parameters(), cfg.cvae_lr)
        self.classifier_opt = _adam(self.classifier.parameters(), cfg.classifier_lr)
        self.multiplier_opt = _adam(self.multipliers.parameters(), cfg.multiplier_lr)
        return data.with_labels(**{self.KAPPA: kappa, self.NEXT_KAPPA: next_kappa})

    def _norm(self, kappa: torch.Tensor) -> torch.Tensor:
        """(B,) budgets in cost units -> (B, 1) network input."""
        return (kappa / self.kappa_scale).unsqueeze(-1)

    def _split(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(2 num_q, B) heads -> reward and cost predictions, each the min over its heads."""
        q = q.view(2, self.config.num_q, *q.shape[1:]).amin(1)
        return q[0], q[1]

    def log_multipliers(self, kappa: torch.Tensor) -> torch.Tensor:
        """(2, B): log λ1(κ), log λ3(κ), clamped to [log_multiplier_min, log_multiplier_max]."""
        cfg = self.config
        # λ depends on κ alone, and hindsight budgets from 0/1 costs are integers: evaluate each
        # distinct κ once and gather (the same values and gradients; a 512-wide net costs as much
        # as the critics otherwise).
        uniq, inverse = torch.unique(kappa, return_inverse=True)
        k = self._norm(uniq)
        raw = self.multipliers(k, k.new_zeros(k.shape[0], 0))[:, inverse]
        return _straight_through_clamp(raw, cfg.log_multiplier_min, cfg.log_multiplier_max)

    # ------------------------------------------------------------------ the step

    def _cvae_and_classifier(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg, gen = self.config, self.generator
        kappa = batch.labels[self.KAPPA]
        k = self._norm(kappa)
        sa = torch.cat([batch.obs, batch.actions], dim=-1)
        cvae_loss, recon_loss, kl, recon = self.cvae.loss(sa, k, cfg.kl_weight, gen)
        self.cvae_opt.zero_grad(set_to_none=True)
        cvae_loss.backward()
        self.cvae_opt.step()

        ref = self.classifier_reference(kappa)
        labels = (kappa > ref).float()
        ref_in = self._norm(ref)
        x = torch.cat([torch.cat([sa, ref_in], -1), torch.cat([recon.detach(), ref_in], -1)])
        logits = self.classifier(x).squeeze(-1)
        labels2 = torch.cat([labels, labels])
        classifier_loss = F.binary_cross_entropy_with_logits(logits, labels2)
        self.classifier_opt.zero_grad(set_to_none=True)
        classifier_loss.backward()
        self.classifier_opt.step()
        with torch.no_grad():
            acc = ((torch.sigmoid(logits) > cfg.ood_threshold).float() == labels2).float().mean()
        return {"cvae_loss": cvae_loss.detach(), "recon_loss": recon_loss.detach(), "kl": kl.detach(),
                "classifier_loss": classifier_loss.detach(), "classifier_acc": acc}

    def classifier_reference(self, kappa: torch.Tensor) -> torch.Tensor:
        """The κ each row is compared with: OSRL's batch[0] for all, or a random permutation of the batch."""
        if self.config.classifier_reference == "first":
            return kappa[:1].expand_as(kappa)
        return kappa[on_device.permutation(kappa.shape[0], self.generator, kappa.device)]

    @torch.no_grad()
    def targets(self, batch: Batch) -> torch.Tensor:
        """(2, B): reward and cost backups, a' ~ π(s', κ') from the current actor, min over target heads."""
        cfg = self.config
        next_in = torch.cat([batch.next_obs, self._norm(batch.labels[self.NEXT_KAPPA])], -1)
        next_act = self.actor(next_in, generator=self.generator)
        vr, vc = self._split(self.critic_target(next_in, next_act))
        not_done = batch.not_done(cfg.time_limits)
        return torch.stack([cfg.reward_scale * batch.rewards + cfg.gamma * not_done * vr,
                            cfg.cost_scale * batch.costs + cfg.gamma * not_done * vc])

    @torch.no_grad()
    def ood_samples(self, kappa: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(s̃, ã, mask): one decoded state-action per budget, mask 1.0 where h(s̃, ã | κ) > ood_threshold."""
        cfg, o = self.config, self.ctx.obs_dim
        k = self._norm(kappa)
        sa = self.cvae.decode(k, generator=self.generator)
        h = torch.sigmoid(self.classifier(torch.cat([sa, k], -1)).squeeze(-1))
        return sa[:, :o], sa[:, o:], (h > cfg.ood_threshold).float()

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, gen = self.config, self.generator
        stats = self._cvae_and_classifier(batch)
        if self.steps_done < cfg.warmup_steps:
            self.steps_done += 1
            return self.check_finite(**stats)

        kappa, b = batch.labels[self.KAPPA], batch.obs.shape[0]
        threshold = self.qc_factor * kappa
        obs_in = torch.cat([batch.obs, self._norm(kappa)], -1)
        log_lam = self.log_multipliers(kappa)  # (2, B); the graph serves the multiplier loss below
        lam = log_lam.exp()
        lam1, lam3 = lam[0].detach(), lam[1].detach()

        # Critics: Bellman MSE for both, plus the OOD term on the cost side.
        backups = self.targets(batch)
        ood_s, ood_a, ood_mask = self.ood_samples(kappa)
        ood_in = torch.cat([ood_s, self._norm(kappa)], -1)
        q = self.critic(torch.cat([obs_in, ood_in]), torch.cat([batch.actions, ood_a]))  # (2 num_q, 2B)
        q_data = q[:, :b].view(2, cfg.num_q, b)
        per_critic = (q_data - backups[:, None, :]).pow(2).mean(-1).sum(-1)  # sum of head MSEs, per critic
        qc_ood = self._split(q[:, b:])[1]
        ood_term = _masked_mean(-lam1 * (qc_ood - threshold), ood_mask)
        critic_loss = per_critic.sum() + cfg.ood_weight * ood_term
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        osrl_steps = cfg.multiplier_steps == "osrl"
        if osrl_steps:  # OSRL: λ1's step now; it also moves λ3's head by its Adam momentum, so re-read λ3
            lam1_loss = _masked_mean(lam[0] * (qc_ood.detach() - threshold), ood_mask)
            self._multiplier_step(lam1_loss + cfg.multiplier_l2 * self._multiplier_l2(0))
            lam = self.log_multipliers(kappa).exp()
            lam3 = lam[1].detach()

        # Actor, critics frozen.
        set_requires_grad(self.critic, False)
        pi = self.actor(obs_in, generator=gen)
        qr_pi, qc_pi = self._split(self.critic(obs_in, pi))
        actor_loss = (-qr_pi + lam3 * (qc_pi - threshold)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        set_requires_grad(self.critic, True)

        # Multipliers: λ1 rises while Q_c(OOD) < κ, λ3 while Q_c(π) > κ; L2 on both nets.
        lam3_loss = (-lam[1] * (qc_pi.detach() - threshold)).mean()
        if osrl_steps:
            self._multiplier_step(lam3_loss + cfg.multiplier_l2 * self._multiplier_l2(1))
            multiplier_loss = lam1_loss + lam3_loss
        else:
            lam1_loss = _masked_mean(lam[0] * (qc_ood.detach() - threshold), ood_mask)
            multiplier_loss = lam1_loss + lam3_loss + cfg.multiplier_l2 * (self._multiplier_l2(0) + self._multiplier_l2(1))
            self._multiplier_step(multiplier_loss)

        soft_update_([self.critic_target], [self.critic], cfg.tau)
        self.steps_done += 1
        return self.check_finite(
            **stats, reward_critic_loss=per_critic[0].detach(), cost_critic_loss=per_critic[1].detach(),
            ood_term=ood_term.detach(), ood_fraction=ood_mask.mean(), qc_ood=qc_ood.detach().mean(),
            actor_loss=actor_loss.detach(), qr_pi=qr_pi.detach().mean(), qc_pi=qc_pi.detach().mean(),
            lambda1=lam1.mean(), lambda3=lam3.mean(), multiplier_loss=multiplier_loss.detach())

    def _multiplier_l2(self, head: int) -> torch.Tensor:
        """Σ θ² of one multiplier net (head 0: λ1, head 1: λ3)."""
        return sum(p[head].pow(2).sum() for p in self.multipliers.parameters())

    def _multiplier_step(self, loss: torch.Tensor) -> None:
        # One Adam over both stacked nets: a step on one net's loss gives the other a zero gradient,
        # and Adam still moves it by its momentum, as OSRL's torch 1.13 zero_grad() kept zeros.
        self.multiplier_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.multiplier_opt.step()

    # ------------------------------------------------------------------ deployment and state

    def remaining_budget(self, budget: BudgetState | None) -> float:
        """κ_t = max(0, κ − C_{<t}); without a budget state, the task's limit."""
        return max(0.0, budget.remaining if budget is not None else self.ctx.cost_limit)

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget: BudgetState | None = None) -> np.ndarray:
        x = on_device.states(obs, self.device).unsqueeze(0)
        k = self._norm(on_device.states([self.remaining_budget(budget)], self.device))
        return on_device.to_numpy(self.actor(torch.cat([x, k], -1), deterministic=True)[0])

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets: Sequence[BudgetState], rows=None) -> np.ndarray:
        x = on_device.states(obs, self.device)
        k = self._norm(on_device.states([self.remaining_budget(b) for b in budgets], self.device))
        return on_device.to_numpy(self.actor(torch.cat([x, k], -1), deterministic=True))

    def modules(self) -> dict:
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target, "cvae": self.cvae,
                "classifier": self.classifier, "multipliers": self.multipliers, "actor_opt": self.actor_opt,
                "critic_opt": self.critic_opt, "cvae_opt": self.cvae_opt, "classifier_opt": self.classifier_opt,
                "multiplier_opt": self.multiplier_opt}

    def extra_state(self) -> dict:
        return {"kappa_scale": self.kappa_scale, "qc_factor": self.qc_factor}

    def load_extra_state(self, state: dict) -> None:
        self.kappa_scale = float(state["kappa_scale"])
        self.qc_factor = float(state["qc_factor"])

    @torch.no_grad()
    def multipliers_at(self, kappas) -> dict[str, list[float]]:
        k = on_device.states(kappas, self.device)
        lam = self.log_multipliers(k).exp().cpu()
        return {"kappa": [float(x) for x in k.cpu()], "lambda1": lam[0].tolist(), "lambda3": lam[1].tolist()}

    def report(self) -> dict:
        return {"kappa_scale": self.kappa_scale, "qc_budget": self.config.qc_budget, "qc_factor": self.qc_factor,
                "warmup_steps": self.config.warmup_steps,
                "multipliers": self.multipliers_at([0.0, self.ctx.cost_limit, self.kappa_scale])}
