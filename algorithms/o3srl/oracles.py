"""Offline RL oracles for Lagrangian methods: a learner that trains on rewards handed in per batch.

An oracle holds one or more named critics, each trained on its own per-transition signal (the
shaped reward r - lambda (c - threshold), or a plain reward and a plain cost), and an actor that
maximises a weighted sum of them. ``value`` is the oracle's own estimate of a critic's value of
its current policy on a batch: what O3SRL's bandit is fed, with no off-policy evaluation.
"""

from __future__ import annotations

import copy
import importlib

import torch
import torch.nn.functional as F

from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import check_time_limits
from o3bench.algorithms.core.ensemble import CriticEnsemble, frozen_copy, set_requires_grad, soft_update_
from o3bench.algorithms.core.networks import DeterministicActor, TwinQ, mlp, seeded_init
from o3bench.algorithms.core.sampling import Batch

TWIN_RULES = ("min", "mean", "max")


def combine_twins(rule: str, q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """min (TD3's clipped double Q), mean, or max (pessimistic for a quantity kept low) of two heads."""
    if rule == "max":
        return torch.maximum(q1, q2)
    if rule == "mean":
        return 0.5 * (q1 + q2)
    return torch.minimum(q1, q2)


class Oracle:
    """What every oracle shares: named critics, the actor, state normalisation, re-initialisation.

    The critics are twins (clipped double Q), all of them heads of one ``CriticEnsemble``: critic i
    of ``critic_names`` owns heads 2i and 2i + 1, so reward and cost twins are scored by one batched
    call per layer (``twins``). They are drawn as separate ``TwinQ`` MLPs and copied in, so a seed
    gives the same initial weights as separate networks would.

    Subclasses take their own hyperparameters as keyword arguments and build their networks in
    ``_build`` (called under a seeded RNG, so re-initialisation is reproducible).
    """

    options: tuple[str, ...] = ()  # names of the subclass's own hyperparameters
    # Set with the reason by an oracle that cannot leave the CPU (``to`` refuses other devices).
    cpu_only: str | None = None

    def __init__(self, obs_dim: int, act_dim: int, critics: list[str], generator: torch.Generator,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None, hidden: int = 256,
                 lr: float = 3e-4, gamma: float = 0.99, tau: float = 0.005, time_limits: str = "bootstrap",
                 target_twin: dict[str, str] | None = None, read_twin: dict[str, str] | None = None) -> None:
        self.obs_dim, self.act_dim, self.hidden, self.lr = obs_dim, act_dim, hidden, lr
        self.critic_names = list(critics)
        check_time_limits(time_limits)
        self.time_limits = time_limits  # how truncations enter every backup (algorithms.core.budget)
        # How each critic's twin heads combine: in its own bootstrap target, and where the actor and
        # the feedback read it. "min" everywhere is TD3's clipped double Q; a cost critic may read the
        # larger twin (pessimistic) without compounding that choice through its target (O3SRL's
        # cost_target_twin / cost_read_twin).
        for rules in (target_twin or {}, read_twin or {}):
            for name, rule in rules.items():
                if rule not in TWIN_RULES:
                    raise ValueError(f"twin rule {rule!r} for critic {name!r} is not one of {', '.join(TWIN_RULES)}")
        self.target_twin = {n: (target_twin or {}).get(n, "min") for n in self.critic_names}
        self.read_twin = {n: (read_twin or {}).get(n, "min") for n in self.critic_names}
        self.generator = generator
        self.gamma, self.tau = gamma, tau
        self.obs_mean = obs_mean if obs_mean is not None else torch.zeros(obs_dim)
        self.obs_std = obs_std if obs_std is not None else torch.ones(obs_dim)
        self.device = self.obs_mean.device  # where the networks live (``to``)
        self.updates = 0
        self.reinitialise()

    def to(self, device: torch.device | str) -> "Oracle":
        """Networks and state statistics moved to ``device``; a later ``reinitialise`` builds there."""
        if self.cpu_only and torch.device(device).type != "cpu":
            raise ValueError(f"oracle {getattr(self, 'name', type(self).__name__)!r} runs on the CPU only: {self.cpu_only}")
        self.device = torch.device(device)
        self.obs_mean, self.obs_std = self.obs_mean.to(self.device), self.obs_std.to(self.device)
        on_device.move_modules(self.modules(), self.device)
        return self

    def reinitialise(self) -> None:
        """Fresh networks and optimisers (used when O3SRL's warm start is switched off), built on
        the CPU from the generator's seed (the same weights on every device), then moved."""
        with seeded_init(self.generator):
            self.actor = DeterministicActor(self.obs_dim, self.act_dim, self.hidden)
            twins = [TwinQ(self.obs_dim, self.act_dim, self.hidden) for _ in self.critic_names]
            self._build()
            self.critics = CriticEnsemble(self.obs_dim, self.act_dim, 2 * len(twins), self.hidden).load_from_mlps(
                [q for twin in twins for q in (twin.q1, twin.q2)])
        self.critic_targets = frozen_copy(self.critics)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=self.lr)
        if self.device.type != "cpu":
            self.to(self.device)

    def _build(self) -> None:
        """Networks beyond the actor and the twin critics."""

    def twins(self, obs: torch.Tensor, act: torch.Tensor, target: bool = False) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Every critic's two heads at (obs, act), from one call of the ensemble (or of its target copy)."""
        q = (self.critic_targets if target else self.critics)(obs, act).view(len(self.critic_names), 2, -1)
        return {n: (q[i, 0], q[i, 1]) for i, n in enumerate(self.critic_names)}

    def twin_loss(self, obs: torch.Tensor, act: torch.Tensor, targets: dict[str, torch.Tensor]) -> torch.Tensor:
        """Sum over critics and twins of the MSE to each critic's target (one ensemble call)."""
        q = self.critics(obs, act).view(len(self.critic_names), 2, -1)
        y = torch.stack([targets[n] for n in self.critic_names]).unsqueeze(1)
        return (q - y).pow(2).mean(-1).sum()

    def twin_target(self, critic: str, q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
        """The twins of ``critic`` combined as its bootstrap target reads them."""
        return combine_twins(self.target_twin[critic], q1, q2)

    def twin_read(self, critic: str, q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
        """The twins of ``critic`` combined as the actor's term and the feedback read them."""
        return combine_twins(self.read_twin[critic], q1, q2)

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(self.normalise(obs))

    def modules(self) -> dict:
        return {"actor": self.actor, "critics": self.critics, "critic_targets": self.critic_targets,
                "actor_opt": self.actor_opt, "critic_opt": self.critic_opt}


class TD3BCOracle(Oracle):
    """TD3+BC (Fujimoto & Gu 2021): TD3 with a behaviour-cloning term, lambda_bc = alpha / mean|Q|.

    Defaults from the paper: lr 3e-4, tau 0.005, target noise 0.2 clipped at 0.5, policy delay 2,
    alpha 2.5, 2 x 256 MLPs; states normalised with the dataset mean and std.
    """

    options = ("policy_noise", "noise_clip", "policy_freq", "alpha")

    def __init__(self, *args, policy_noise: float = 0.2, noise_clip: float = 0.5, policy_freq: int = 2,
                 alpha: float = 2.5, bc_critics: tuple[str, ...] | None = None, **kwargs) -> None:
        self.policy_noise, self.noise_clip, self.policy_freq, self.alpha = policy_noise, noise_clip, policy_freq, alpha
        # Critics whose (weighted) actor term sets lambda_bc = alpha / mean|Q|; None: all of them.
        # O3SRL's separate critics use the reward critic alone, so neither the arm's lambda nor the
        # lambda * threshold offset of the cost critic moves the balance of RL and BC.
        self.bc_critics = tuple(bc_critics) if bc_critics is not None else None
        super().__init__(*args, **kwargs)

    def _build(self) -> None:
        self.actor_target = copy.deepcopy(self.actor)

    def update(self, batch: Batch, signals: dict[str, torch.Tensor], actor_weights: dict[str, float]) -> dict[str, torch.Tensor]:
        """One gradient step: every critic on its signal; the actor (every policy_freq steps) on
        sum_k w_k Q_k plus the BC term."""
        obs, next_obs = self.normalise(batch.obs), self.normalise(batch.next_obs)
        with torch.no_grad():
            noise = on_device.normal(batch.actions.shape, self.generator, obs.device) * self.policy_noise
            next_act = (self.actor_target(next_obs) + noise.clamp(-self.noise_clip, self.noise_clip)).clamp(-1.0, 1.0)
            not_done = batch.not_done(self.time_limits)
            next_q = self.twins(next_obs, next_act, target=True)
            targets = {n: signals[n] + self.gamma * not_done * self.twin_target(n, *next_q[n]) for n in self.critic_names}
        critic_loss = self.twin_loss(obs, batch.actions, targets)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.detach()}
        self.updates += 1
        if self.updates % self.policy_freq == 0:
            pi = self.actor(obs)
            # The actor's gradient needs no critic weight gradients (they would be discarded).
            set_requires_grad(self.critics, False)
            q_pi = self.twins(obs, pi)
            set_requires_grad(self.critics, True)
            # TD3's actor follows Q1; a critic read another way (a cost critic's max) follows that rule.
            terms = {n: w * (q_pi[n][0] if self.read_twin[n] == "min" else self.twin_read(n, *q_pi[n]))
                     for n, w in actor_weights.items() if w != 0.0}
            zero = torch.zeros(len(obs), device=obs.device)
            q = sum(terms.values(), zero)  # all weights zero: pure behaviour cloning
            scale = q if self.bc_critics is None else sum((terms[n] for n in self.bc_critics if n in terms), zero)
            lmbda = self.alpha / scale.abs().mean().detach().clamp_min(1e-6)
            actor_loss = -lmbda * q.mean() + F.mse_loss(pi, batch.actions)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            soft_update_([self.actor_target, self.critic_targets], [self.actor, self.critics], self.tau)
            out["actor_loss"] = actor_loss.detach()
        return out

    @torch.no_grad()
    def value(self, states: torch.Tensor, critic: str) -> float:
        """Mean over ``states`` (raw, unnormalised) of one critic's Q(s, pi(s)), twins read by its read rule."""
        obs = self.normalise(states)
        return float(self.twin_read(critic, *self.twins(obs, self.actor(obs))[critic]).mean())

    def modules(self) -> dict:
        return {**super().modules(), "actor_target": self.actor_target}


class GaussianActor(torch.nn.Module):
    """IQL's stochastic policy: N(tanh(net(s)), diag(exp(log_std))^2), log_std a state-independent
    parameter clamped to [-20, 2] (the IQL paper's continuous-control policy, as in CORL's IQL
    ``GaussianPolicy``: tanh-bounded mean, no tanh squashing of samples, so data actions at +-1 keep a
    finite log-likelihood). ``forward`` returns the mean, which is also the mode: the deterministic
    action that is deployed and evaluated. ``net`` is the same 2-layer MLP a ``DeterministicActor``
    holds, so both actors start from the same weights; ``log_std`` starts at 0."""

    log_std_min, log_std_max = -20.0, 2.0

    def __init__(self, net: torch.nn.Module, act_dim: int) -> None:
        super().__init__()
        self.net = net
        self.log_std = torch.nn.Parameter(torch.zeros(act_dim))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))

    def loc_scale(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self(obs)
        return loc, self.log_std.clamp(self.log_std_min, self.log_std_max).exp().expand_as(loc)

    def dist(self, obs: torch.Tensor) -> torch.distributions.Distribution:
        return independent_normal(*self.loc_scale(obs))


def independent_normal(loc: torch.Tensor, scale: torch.Tensor) -> torch.distributions.Distribution:
    """A diagonal Gaussian whose log_prob sums over the action dimensions."""
    return torch.distributions.Independent(torch.distributions.Normal(loc, scale), 1)


class IQLOracle(Oracle):
    """IQL (Kostrikov et al. 2022): expectile V, TD Q on V(s'), advantage-weighted behaviour cloning.

    Defaults from the paper: expectile 0.7, inverse temperature beta 3, weights clipped at 100,
    lr 3e-4, tau 0.005, 2 x 256 MLPs. ``iql_actor`` picks the policy extraction:

    - ``"deterministic"`` (default): a deterministic actor with an advantage-weighted MSE,
      mean_b w_b ||pi(s_b) - a_b||^2 (CORL's deterministic variant), so the deployed policy is a plain
      s -> a map like TD3+BC's;
    - ``"gaussian"``: the paper's extraction, -mean_b w_b log pi(a_b | s_b) with the
      ``GaussianActor`` above (tanh-bounded mean, state-independent log-std); it deploys the mean.
      This is the objective of TorchRL's ``IQLLoss`` (oracle ``torchrl_iql``).

    w_b = min(exp(beta A_b), 100), A = sum_k w_k (min(Q1, Q2)_target(s, a) - V(s)), detached.

    ``value`` (``iql_feedback``): ``policy_q`` (default) is the mean Q(s, pi(s)) of a critic, twins read
    by its read rule: IQL's Q and V never query the actor, so with separate reward and cost critics
    they are functions of the data alone, and only the actor (trained on A_r - lambda A_c) carries the
    arms' history; reading Q at pi(s) makes the feedback a value of the current policy. ``state_value``
    is IQL's own V(s), the in-support optimum of the critic's signal, which in separate mode is the
    same for every arm and every policy.
    """

    options = ("expectile", "beta", "iql_actor", "iql_feedback", "iql_cost_expectile")
    actor_kinds = ("deterministic", "gaussian")
    feedback_kinds = ("policy_q", "state_value")
    cost_expectiles = ("upper", "lower", "mean")

    def __init__(self, *args, expectile: float = 0.7, beta: float = 3.0, max_weight: float = 100.0,
                 iql_actor: str = "deterministic", iql_feedback: str = "policy_q", iql_cost_expectile: str = "upper",
                 **kwargs) -> None:
        if iql_actor not in self.actor_kinds:
            raise ValueError(f"iql_actor = {iql_actor!r} is not one of {', '.join(self.actor_kinds)}")
        if iql_feedback not in self.feedback_kinds:
            raise ValueError(f"iql_feedback = {iql_feedback!r} is not one of {', '.join(self.feedback_kinds)}")
        if iql_cost_expectile not in self.cost_expectiles:
            raise ValueError(f"iql_cost_expectile = {iql_cost_expectile!r} is not one of "
                             f"{', '.join(self.cost_expectiles)}")
        self.expectile, self.beta, self.max_weight, self.iql_actor = expectile, beta, max_weight, iql_actor
        self.iql_feedback, self.iql_cost_expectile = iql_feedback, iql_cost_expectile
        super().__init__(*args, **kwargs)
        # Each critic's V is its Q's expectile: the reward's (and the shaped reward's) the upper tau, IQL's
        # in-support optimum; a separate cost critic's as iql_cost_expectile says (see O3SRLConfig).
        cost_tau = {"upper": expectile, "lower": 1.0 - expectile, "mean": 0.5}[iql_cost_expectile]
        self.value_expectiles = {n: cost_tau if n == "cost" else expectile for n in self.critic_names}

    def _build(self) -> None:
        if self.iql_actor == "gaussian":  # the same MLP (no extra draws), plus a log-std parameter
            self.actor = GaussianActor(self.actor.net, self.act_dim)
        self.values = torch.nn.ModuleDict({n: mlp(self.obs_dim, 1, self.hidden) for n in self.critic_names})
        self.value_opt = torch.optim.Adam(self.values.parameters(), lr=self.lr)

    def update(self, batch: Batch, signals: dict[str, torch.Tensor], actor_weights: dict[str, float]) -> dict[str, torch.Tensor]:
        obs, next_obs = self.normalise(batch.obs), self.normalise(batch.next_obs)
        not_done = batch.not_done(self.time_limits)
        value_loss = torch.zeros((), device=obs.device)
        advantage = torch.zeros(len(obs), device=obs.device)
        with torch.no_grad():  # what the value and critic losses regress onto
            q_data = self.twins(obs, batch.actions, target=True)
            q_targets = {n: self.twin_target(n, *q_data[n]) for n in self.critic_names}
            next_vs = {n: self.values[n](next_obs).squeeze(-1) for n in self.critic_names}
        targets = {}
        for n in self.critic_names:
            next_v = next_vs[n]
            v = self.values[n](obs).squeeze(-1)
            diff = q_targets[n] - v
            tau_n = self.value_expectiles[n]
            weight = torch.where(diff > 0, tau_n, 1.0 - tau_n)
            value_loss = value_loss + (weight * diff.pow(2)).mean()
            targets[n] = signals[n] + self.gamma * not_done * next_v
            w = actor_weights.get(n, 0.0)
            if w != 0.0:
                advantage = advantage + w * diff.detach()
        critic_loss = self.twin_loss(obs, batch.actions, targets)
        self.value_opt.zero_grad(set_to_none=True)
        value_loss.backward()
        self.value_opt.step()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        weights = torch.exp(self.beta * advantage).clamp(max=self.max_weight)
        if self.iql_actor == "gaussian":
            actor_loss = -(weights * self.actor.dist(obs).log_prob(batch.actions)).mean()
        else:
            actor_loss = (weights * (self.actor(obs) - batch.actions).pow(2).sum(-1)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        soft_update_([self.critic_targets], [self.critics], self.tau)
        self.updates += 1
        return {"critic_loss": critic_loss.detach(), "value_loss": value_loss.detach(), "actor_loss": actor_loss.detach()}

    @torch.no_grad()
    def value(self, states: torch.Tensor, critic: str) -> float:
        """Mean over ``states`` (raw, unnormalised) of Q(s, pi(s)) or V(s) for one critic (``iql_feedback``)."""
        obs = self.normalise(states)
        if self.iql_feedback == "state_value":
            return float(self.values[critic](obs).mean())
        return float(self.twin_read(critic, *self.twins(obs, self.actor(obs))[critic]).mean())

    def modules(self) -> dict:
        return {**super().modules(), "values": self.values, "value_opt": self.value_opt}


class LazyOracle:
    """A registry entry for an oracle in an optional backend: its module (and the backend) are imported
    only when the oracle is built, so o3bench imports without them. ``options`` is known up front,
    because O3SRL reads it before building."""

    def __init__(self, target: str, options: tuple[str, ...]) -> None:
        self.target, self.options = target, options

    def __call__(self, *args, **kwargs) -> Oracle:
        module, name = self.target.split(":")
        return getattr(importlib.import_module(module), name)(*args, **kwargs)


ORACLES = {
    "td3bc": TD3BCOracle,
    "iql": IQLOracle,
    # TorchRL's TD3BCLoss behind the same interface (pip install 'o3bench[torchrl]').
    "torchrl_td3bc": LazyOracle("o3bench.algorithms.o3srl.torchrl_oracle:TorchRLTD3BCOracle", TD3BCOracle.options),
    # TorchRL's IQLLoss, equal to the native iql with iql_actor = "gaussian" (which it requires).
    "torchrl_iql": LazyOracle("o3bench.algorithms.o3srl.torchrl_iql_oracle:TorchRLIQLOracle", IQLOracle.options),
}


def build_oracle(cfg, obs_dim: int, act_dim: int, critic_names: list[str], generator: torch.Generator,
                 obs_mean: torch.Tensor | None, obs_std: torch.Tensor | None) -> Oracle:
    """The oracle ``cfg.oracle`` with the config's hyperparameters, as O3SRL and Le et al. 2019 build it.

    ``cfg`` carries O3SRL's oracle options (``oracle``, ``hidden``, ``lr``, ``gamma``, ``tau``,
    ``time_limits``, ``critic_mode``, ``cost_target_twin``, ``cost_read_twin``, ``bc_normaliser`` and
    each oracle class's own ``options``)."""
    oracle_cls = ORACLES[cfg.oracle]
    extra: dict = {}
    if "cost" in critic_names:
        extra.update(target_twin={"cost": cfg.cost_target_twin}, read_twin={"cost": cfg.cost_read_twin})
    if cfg.oracle == "td3bc" and cfg.bc_normaliser == "reward_critic" and cfg.critic_mode == "separate":
        extra["bc_critics"] = ("reward",)
    return oracle_cls(obs_dim, act_dim, critic_names, generator, obs_mean, obs_std, hidden=cfg.hidden, lr=cfg.lr,
                      gamma=cfg.gamma, tau=cfg.tau, time_limits=cfg.time_limits,
                      **{k: getattr(cfg, k) for k in oracle_cls.options}, **extra)


def lagrangian_signals(batch: Batch, critic_names: list[str], lam: float, shift: float,
                       reward_scale: float) -> dict[str, torch.Tensor]:
    """Per-transition signals of the relabelled reward r - lam (c - shift): the shaped reward itself
    (``shaped``), or its parts, the scaled reward (``reward``) and the shifted cost (``cost``)."""
    r = batch.rewards * reward_scale
    out = {}
    if "shaped" in critic_names:
        out["shaped"] = r - lam * (batch.costs - shift)
    if "reward" in critic_names:
        out["reward"] = r
    if "cost" in critic_names:
        out["cost"] = batch.costs - shift
    return out


def lagrangian_actor_weights(critic_mode: str, lam: float) -> dict[str, float]:
    """The actor's objective: the shaped critic (``single``), or Q_r - lam Q_c (``separate``, equal by linearity)."""
    if critic_mode == "single":
        return {"shaped": 1.0}
    return {"reward": 1.0, "cost": -lam}
