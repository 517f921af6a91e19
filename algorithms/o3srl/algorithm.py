"""O3SRL: Online Optimization for Offline Safe RL (Chemingui et al., NeurIPS 2025, arXiv 2510.22027).

The paper casts offline safe RL as the Lagrangian game

    min_{lambda >= 0} max_pi  L(pi, lambda) = V^pi of the reward  r - lambda (c - (1 - gamma) kappa)

and solves it with a no-regret lambda-player against an offline RL best response (Algorithm 2):

1. Discretise Lambda = [0, C] into K arms lambda^(1..K).                        (``arms``)
2. Each round t: draw an arm from EXP3's distribution, relabel every sampled
   transition r' = r - lambda_t (c - threshold), and let the oracle (TD3+BC by
   default) take M gradient steps, warm-started from the previous round.      (``update``)
3. Feed the lambda-player the oracle's own value estimate of the Lagrangian
   for the played arm; no off-policy evaluation.                              (``_end_round``)
4. Deploy the last iterate pi_T (the mixture of iterates is for the analysis). (``act``)

Established: the game, the relabelling, EXP3 over K arms, M steps per round, warm start, last
iterate, TD3+BC/IQL oracles. Reconstructed (not public; each a switch below, defaults documented
in the README): the arm grid, the feedback signal and its rescaling to [0, 1], EXP3's learning
rate and exploration, how the episode limit maps to the per-step threshold, the reward scale.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from o3bench.algorithms.base import Algorithm, BaseConfig, TaskContext, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import THRESHOLD_MAPPINGS, TIME_LIMITS, CostThreshold, cost_threshold, horizon_discount
from o3bench.algorithms.o3srl.exp3 import Exp3, theory_eta
from o3bench.algorithms.core.mixture import member_for_episode
from o3bench.algorithms.o3srl.oracles import ORACLES, TWIN_RULES, build_oracle, lagrangian_actor_weights, lagrangian_signals
from o3bench.algorithms.core.sampling import Batch, TransitionData

LEARNERS = ("exp3", "hedge", "ogd", "fixed")
FEEDBACKS = ("lagrangian_critic", "split_critics", "cost_violation")
NORMALISATIONS = ("running_minmax", "fixed_bounds", "none")
FEEDBACK_STATES = ("initial", "batch")
OUTPUTS = ("last_iterate", "uniform_mixture")
BC_NORMALISERS = ("reward_critic", "lagrangian")
RENAMED_MAPPINGS = {"osrl": "osrl_scaled", "uniform": "matched"}  # earlier names of threshold_mapping values


@dataclass
class O3SRLConfig(BaseConfig):
    oracle: str = doc("offline RL oracle: td3bc, iql, or the optional TorchRL backend torchrl_td3bc / "
                      "torchrl_iql (the latter with iql_actor = gaussian)", "td3bc")
    lambda_learner: str = doc("lambda-player: exp3 (bandit over arms), hedge (full information over arms, needs "
                              "split_critics feedback), ogd (projected gradient on continuous lambda), fixed "
                              "(one arm, the fixed-lambda baseline)", "exp3")
    arm_feedback: str = doc("loss fed to the lambda-player: lagrangian_critic (the oracle critic's estimate of "
                            "L(pi_t, lambda_k) on the batch), split_critics (Q_r - lambda_k (Q_c - kappa) from "
                            "separate reward and cost critics), cost_violation (-lambda_k (Q_c - kappa))",
                            "lagrangian_critic")
    feedback_states: str = doc("states the feedback's values average over: batch (the round's last training "
                               "batch, a mixture of the behaviour policies' state distributions) or initial (the "
                               "dataset's episode start states, where V^pi and so L(pi, lambda) are defined)",
                               "batch")
    max_start_states: int = doc("at most this many start states (an evenly spaced subset) for initial feedback",
                                2048)
    feedback_normalization: str = doc("rescaling of the feedback to [0, 1]: running_minmax (range of the values "
                                      "the lambda-player has seen so far: the played arm's under EXP3, every arm's "
                                      "under Hedge; reset at a zoom), fixed_bounds (from the data's per-step reward "
                                      "range and lambda_max), none (the raw values, unclipped: EXP3's bound no "
                                      "longer holds; size eta to their scale)", "running_minmax")
    lambda_max: float = doc("C: the arms span [0, C]", 5.0)
    num_arms: int = doc("K: number of lambda arms", 5)
    grid: str = doc("arm placement: uniform on [0, C], or adaptive (uniform, then every grid_zoom_every "
                    "rounds the grid halves its width around the most probable arm; EXP3 restarts with its "
                    "eta sized to the rounds left in the phase and a fresh feedback range)", "uniform")
    grid_zoom_every: int = doc("rounds between zooms of the adaptive grid (0: grid_zooms zooms evenly over the run)", 0)
    grid_zooms: int = doc("zooms of the adaptive grid when grid_zoom_every = 0", 5)
    fixed_arm: int = doc("arm index played when lambda_learner = fixed", 0)
    eta: str = doc("learning rate over R rounds: 'theory' = sqrt(2 ln K / (K R)) for EXP3, sqrt(2 ln K / R) "
                   "for Hedge (full information needs no 1/K); 'theory_half' = the same with ln K for 2 ln K; "
                   "or a number", "theory")
    exploration: float = doc("EXP3 uniform exploration gamma in [0, 1]", 0.0)
    steps_per_round: int = doc("M: oracle gradient steps per bandit round", 10)
    ogd_lr: float = doc("step size of the ogd lambda-player (per round, on Q_c - kappa)", 0.05)
    time_limits: str = doc("how time-limit truncations enter every backup: bootstrap (only terminals stop it; the "
                           "critics estimate infinite-horizon values) or terminal (OSRL's done = terminals | "
                           "timeouts)", "bootstrap")
    threshold_mapping: str = doc("per-step threshold from the episode limit kappa (algorithms.core.budget): matched "
                                 "= kappa / T, whose discounted value under the time_limits backup is what a policy "
                                 "spending kappa per episode accrues (with time_limits = terminal this is OSRL's "
                                 "qc_thres); osrl_scaled = kappa (1 - gamma^T) / T (OSRL's qc_thres times 1 - gamma: "
                                 "with bootstrapped critics the limit becomes kappa (1 - gamma^T)); raw = "
                                 "(1 - gamma) kappa (kappa read as a bound on the discounted cost value)", "matched")
    shaping_constant: bool = doc("add +lambda * threshold to the relabelled reward (else only to the feedback)", True)
    critic_mode: str = doc("separate (a reward and a cost critic, the actor on Q_r - lambda Q_c: the relabelled "
                           "reward's critic by linearity, unmoved when the arm changes) or single (one critic on the "
                           "shaped reward, whose target shifts with every arm; required by the TorchRL oracles)",
                           "separate")
    cost_target_twin: str = doc("how the cost critic's twin heads combine in its own bootstrap target: min (TD3's "
                                "clipped double Q, optimistic for a cost), mean, or max (pessimistic, but it "
                                "compounds: about gamma delta / (1 - gamma) for a per-step twin gap delta)", "mean")
    cost_read_twin: str = doc("how the cost critic's twins combine where the actor's cost term and the feedback read "
                              "them: min, mean or max (pessimistic where the actor could exploit the critic's "
                              "errors, without entering the backup)", "max")
    bc_normaliser: str = doc("TD3+BC's lambda_bc = alpha / mean|Q| with Q: reward_critic (Q_r alone, in critic_mode "
                             "= separate, so the arm's lambda and the lambda * threshold offset do not move the "
                             "RL/BC balance) or lagrangian (Q_r - lambda Q_c, as one critic on the shaped reward "
                             "has it)", "reward_critic")
    output_policy: str = doc("deployed policy: last_iterate, or uniform_mixture (one stored round policy drawn "
                             "per episode)", "last_iterate")
    mixture_snapshots: int = doc("policies stored evenly over training for uniform_mixture", 10)
    reward_scale: float = doc("reward multiplier in training (OSRL family: 0.1); results use raw rewards", 0.1)
    state_norm: bool = doc("normalise states with the dataset mean and std", True)
    warm_start: bool = doc("keep the oracle's networks across rounds (off: re-initialise every round)", True)
    hidden: int = doc("width of the 2-layer MLPs", 256)
    lr: float = doc("Adam learning rate of actor and critics", 3e-4)
    tau: float = doc("target-network averaging", 0.005)
    policy_noise: float = doc("TD3 target policy noise", 0.2)
    noise_clip: float = doc("TD3 target noise clip", 0.5)
    policy_freq: int = doc("TD3 actor update period", 2)
    alpha: float = doc("TD3+BC alpha", 2.5)
    expectile: float = doc("IQL expectile", 0.7)
    beta: float = doc("IQL inverse temperature", 3.0)
    iql_actor: str = doc("IQL policy extraction: deterministic (advantage-weighted MSE) or gaussian (the paper's "
                         "advantage-weighted log-likelihood, tanh-bounded mean, state-independent log-std; deploys "
                         "the mean; required by torchrl_iql)", "deterministic")
    iql_feedback: str = doc("what IQL's value estimate reads: policy_q (Q(s, pi(s)) of the current actor) or "
                            "state_value (V(s), which never queries the actor: with separate critics it is the "
                            "same for every arm and policy)", "policy_q")
    iql_cost_expectile: str = doc("with separate IQL critics, the expectile of the cost critic's V: upper (tau, the "
                                  "reward's: V_c leans to the costliest in-data action, so Q_c is pessimistic), "
                                  "lower (1 - tau: the cheapest, as CAPS's critic of -c) or mean (0.5: the data's "
                                  "average cost-to-go, SARSA-like)", "upper")

    def validate(self) -> None:
        super().validate()
        if self.threshold_mapping in RENAMED_MAPPINGS:
            raise ValueError(f"o3srl: threshold_mapping = {self.threshold_mapping!r} is now called "
                             f"{RENAMED_MAPPINGS[self.threshold_mapping]!r}")
        for name, value, allowed in (("lambda_learner", self.lambda_learner, LEARNERS),
                                     ("arm_feedback", self.arm_feedback, FEEDBACKS),
                                     ("feedback_normalization", self.feedback_normalization, NORMALISATIONS),
                                     ("feedback_states", self.feedback_states, FEEDBACK_STATES),
                                     ("threshold_mapping", self.threshold_mapping, THRESHOLD_MAPPINGS),
                                     ("time_limits", self.time_limits, TIME_LIMITS),
                                     ("cost_target_twin", self.cost_target_twin, TWIN_RULES),
                                     ("cost_read_twin", self.cost_read_twin, TWIN_RULES),
                                     ("bc_normaliser", self.bc_normaliser, BC_NORMALISERS),
                                     ("iql_feedback", self.iql_feedback, ("policy_q", "state_value")),
                                     ("iql_cost_expectile", self.iql_cost_expectile, ("upper", "lower", "mean")),
                                     ("output_policy", self.output_policy, OUTPUTS),
                                     ("critic_mode", self.critic_mode, ("single", "separate")),
                                     ("iql_actor", self.iql_actor, ("deterministic", "gaussian")),
                                     ("grid", self.grid, ("uniform", "adaptive")), ("oracle", self.oracle, tuple(ORACLES))):
            if value not in allowed:
                raise ValueError(f"o3srl: {name} = {value!r} is not one of {', '.join(allowed)}")
        if self.num_arms < 1 or self.lambda_max < 0:
            raise ValueError("o3srl: num_arms must be >= 1 and lambda_max >= 0")
        if not 0 <= self.fixed_arm < self.num_arms:
            raise ValueError(f"o3srl: fixed_arm must be in [0, {self.num_arms - 1}]")
        if self.oracle.startswith("torchrl") and self.critic_mode != "single":
            raise ValueError(f"o3srl: oracle {self.oracle!r} trains one critic, on the shaped reward; it supports "
                             "critic_mode = 'single' with arm_feedback = 'lagrangian_critic': set critic_mode = "
                             "'single' (the default is 'separate')")
        if self.oracle == "iql" and self.critic_mode == "separate" and self.iql_feedback == "state_value" \
                and self.lambda_learner != "fixed":
            raise ValueError("o3srl: IQL's V(s) with separate critics depends on the data alone, so the lambda-player "
                             "would see the same values whatever the arm and the policy; set iql_feedback = "
                             "'policy_q' (the default) or critic_mode = 'single'")
        if self.grid_zooms < 0:
            raise ValueError("o3srl: grid_zooms must be >= 0")
        if self.max_start_states < 1:
            raise ValueError("o3srl: max_start_states must be >= 1")
        if self.steps_per_round < 1:
            raise ValueError("o3srl: steps_per_round must be >= 1")
        if self.lambda_learner == "hedge" and self.arm_feedback == "lagrangian_critic":
            raise ValueError("o3srl: hedge needs every arm's loss each round; use arm_feedback = split_critics "
                             "or cost_violation")
        if self.eta not in ("theory", "theory_half"):
            try:
                float(self.eta)
            except ValueError:
                raise ValueError(f"o3srl: eta must be 'theory', 'theory_half' or a number, got {self.eta!r}") from None


class O3SRL(Algorithm):
    """See the module docstring; the config's switches are listed by ``o3bench algorithms --json``."""

    name = "o3srl"
    description = 'O3SRL (NeurIPS 2025): EXP3 over K Lagrange multipliers around a TD3+BC oracle'
    Config = O3SRLConfig
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")

    def __init__(self, config: O3SRLConfig, ctx: TaskContext, seed: int) -> None:
        super().__init__(config, ctx, seed)
        cfg = self.config
        # 1. The arms: K multipliers on [0, C].
        self.arms = np.linspace(0.0, cfg.lambda_max, cfg.num_arms) if cfg.num_arms > 1 else np.array([cfg.lambda_max])
        self.rounds = max(1, cfg.total_steps // cfg.steps_per_round)
        # The adaptive grid: grid_zooms zooms evenly inside the run (none at its last round).
        self.zoom_every = cfg.grid_zoom_every or max(1, self.rounds // (cfg.grid_zooms + 1))
        self.grid_history: list[list[float]] = [self.arms.tolist()]
        self.bandit = Exp3(cfg.num_arms, self._eta(self._phase_rounds(0)), cfg.exploration)
        # One place (algorithms.core.budget) ties the per-step threshold to the backup's time-limit rule.
        self.budget: CostThreshold = cost_threshold(ctx.cost_limit, cfg.gamma, ctx.episode_len, cfg.time_limits,
                                                    cfg.threshold_mapping)
        self.threshold = self.budget.per_step
        # Discounted value of spending the threshold every step under the critics' backup: the kappa
        # the critics compare with.
        self.kappa_disc = self.budget.value
        self.needs_cost_critic = cfg.critic_mode == "separate" or cfg.arm_feedback != "lagrangian_critic" \
            or cfg.lambda_learner == "ogd"
        self.needs_reward_critic = cfg.critic_mode == "separate" or cfg.arm_feedback == "split_critics"
        self.critic_names = (["shaped"] if cfg.critic_mode == "single" else []) \
            + (["reward"] if self.needs_reward_critic else []) + (["cost"] if self.needs_cost_critic else [])
        self.arm = cfg.fixed_arm if cfg.lambda_learner == "fixed" else 0
        self.lam = float(self.arms[self.arm])
        self.round_index = 0
        self.round_log: list[dict] = []
        self.feedback_lo, self.feedback_hi = np.inf, -np.inf
        self.snapshots: list[dict] = []
        self.start_states: torch.Tensor | None = None
        self._deployed = None
        self.oracle = None  # built in prepare(), once the data statistics are known

    # -- data and oracle ---------------------------------------------------------------------
    def prepare(self, data: TransitionData) -> TransitionData:
        cfg = self.config
        mean, std = data.obs_stats() if cfg.state_norm else (None, None)
        self.oracle = build_oracle(cfg, self.ctx.obs_dim, self.ctx.act_dim, self.critic_names, self.generator,
                                   mean, std)
        starts = data.start_indices()
        if len(starts) > cfg.max_start_states:
            starts = starts[np.linspace(0, len(starts) - 1, cfg.max_start_states).round().astype(int)]
        self.start_states = data.obs[torch.as_tensor(starts)]
        r = data.rewards.numpy() * cfg.reward_scale
        self.reward_step_range = (float(r.min()), float(r.max()))
        if cfg.lambda_learner not in ("fixed", "ogd"):
            self.arm = self.bandit.draw(self.generator)
            self.lam = float(self.arms[self.arm])
        return data

    # -- 2. one gradient step of the oracle on the relabelled rewards -----------------------------
    def signals(self, batch: Batch) -> dict[str, torch.Tensor]:
        cfg = self.config
        return lagrangian_signals(batch, self.critic_names, self.lam, self.threshold if cfg.shaping_constant else 0.0,
                                  cfg.reward_scale)

    def actor_weights(self) -> dict[str, float]:
        return lagrangian_actor_weights(self.config.critic_mode, self.lam)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        if not cfg.warm_start and self.steps_done % cfg.steps_per_round == 0 and self.steps_done > 0:
            self.oracle.reinitialise()
        losses = self.oracle.update(batch, self.signals(batch), self.actor_weights())
        metrics = self.check_finite(**losses)
        self.steps_done += 1
        if self.steps_done % cfg.steps_per_round == 0:
            metrics.update(self._end_round(batch))
        metrics["lambda"] = self.lam
        self._store_snapshot()
        return metrics

    # -- 3. the lambda-player -----------------------------------------------------------------
    def _phase_rounds(self, start_round: int) -> int:
        """Rounds the bandit plays from ``start_round`` until its next restart (a zoom) or the end."""
        if self.config.grid != "adaptive" or self.config.num_arms < 2:
            return self.rounds - start_round
        zooms_done = len(getattr(self, "grid_history", [None])) - 1
        if self._zoom_allowed(zooms_done):
            return min(self.zoom_every, self.rounds - start_round)
        return self.rounds - start_round

    def _zoom_allowed(self, zooms_done: int) -> bool:
        return bool(self.config.grid_zoom_every) or zooms_done < self.config.grid_zooms

    def _eta(self, rounds: int) -> float:
        cfg = self.config
        if cfg.eta not in ("theory", "theory_half"):
            return float(cfg.eta)
        return theory_eta(cfg.num_arms, max(1, rounds), cfg.eta, full_information=cfg.lambda_learner == "hedge")

    def feedback_states(self, batch: Batch) -> torch.Tensor:
        """Where the value estimates are read. The Lagrangian is an expectation over start states; the
        round's batch comes from the behaviour policies' state distribution instead, which on
        datasets rich in unsafe trajectories inflates Q_c (README, O3SRL)."""
        if self.config.feedback_states == "initial" and self.start_states is not None:
            return self.start_states
        return batch.obs

    def arm_losses(self, batch: Batch) -> np.ndarray:
        """Raw loss L(pi_t, lambda_k) estimates (lower is better for the lambda-player): for the
        played arm only (lagrangian_critic) or for every arm (split_critics, cost_violation)."""
        cfg = self.config
        states = self.feedback_states(batch)
        const = 0.0 if cfg.shaping_constant else self.kappa_disc  # the +lambda kappa term if not in the reward
        if cfg.arm_feedback == "lagrangian_critic":
            if cfg.critic_mode == "single":
                value = self.oracle.value(states, "shaped") + self.lam * const
            else:
                value = self.oracle.value(states, "reward") - self.lam * (self.oracle.value(states, "cost") - const)
            losses = np.full(len(self.arms), np.nan)
            losses[self.arm] = value
            return losses
        cost_excess = self.oracle.value(states, "cost") - const  # Q_c - kappa in the discounted scale
        if cfg.arm_feedback == "split_critics":
            return self.oracle.value(states, "reward") - self.arms * cost_excess
        return -self.arms * cost_excess

    def _normalise(self, raw: np.ndarray) -> np.ndarray:
        cfg = self.config
        if cfg.feedback_normalization == "none":
            return raw.copy()
        if cfg.feedback_normalization == "running_minmax":
            # A bandit sees only the played arm's value: the range grows from that alone (Hedge, with
            # full information, from every arm's).
            seen = raw if cfg.lambda_learner == "hedge" else raw[[self.arm]]
            seen = seen[np.isfinite(seen)]
            if len(seen):
                self.feedback_lo = min(self.feedback_lo, float(seen.min()))
                self.feedback_hi = max(self.feedback_hi, float(seen.max()))
            lo, hi = self.feedback_lo, self.feedback_hi
        else:  # fixed_bounds: the extreme per-step shaped rewards, summed over the backup's horizon
            r_lo, r_hi = self.reward_step_range
            lam = cfg.lambda_max
            horizon = horizon_discount(cfg.gamma, self.ctx.episode_len, cfg.time_limits)
            lo = (min(r_lo, 0.0) - lam * (1.0 - self.threshold)) * horizon
            hi = (max(r_hi, 0.0) + lam * self.threshold) * horizon
        scaled = (raw - lo) / (hi - lo) if hi > lo else np.full_like(raw, 0.5)
        return np.clip(scaled, 0.0, 1.0)

    def _end_round(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        probs = self.bandit.probabilities()
        raw = self.arm_losses(batch)
        loss = self._normalise(raw)
        played = self.arm
        if cfg.lambda_learner == "exp3":
            self.bandit.update(played, float(loss[played]))
        elif cfg.lambda_learner == "hedge":
            self.bandit.update_full(loss)
        elif cfg.lambda_learner == "ogd":
            # dL/dlambda = -(V_c - kappa): descend, i.e. raise lambda while the cost critic exceeds kappa.
            excess = self.oracle.value(self.feedback_states(batch), "cost") \
                - (0.0 if cfg.shaping_constant else self.kappa_disc)
            self.lam = float(np.clip(self.lam + cfg.ogd_lr * excess, 0.0, cfg.lambda_max))
        self.round_log.append({
            "round": self.round_index, "step": self.steps_done, "arm": played, "lambda": self.lam,
            "probabilities": [round(float(p), 5) for p in probs],
            "raw_feedback": float(raw[played]) if np.isfinite(raw[played]) else None,
            "feedback": float(loss[played]),
        })
        self.round_index += 1
        if cfg.grid == "adaptive" and self.round_index % self.zoom_every == 0 and len(self.arms) > 1 \
                and self.round_index < self.rounds and self._zoom_allowed(len(self.grid_history) - 1):
            self._zoom()
        if cfg.lambda_learner in ("exp3", "hedge"):
            self.arm = self.bandit.draw(self.generator)
            self.lam = float(self.arms[self.arm])
        return {"feedback": float(loss[played]), "arm": float(played)}

    def _zoom(self) -> None:
        """Adaptive grid (reconstruction): halve the grid's width around the most probable arm."""
        centre = float(self.arms[int(np.argmax(self.bandit.probabilities()))])
        width = (self.arms[-1] - self.arms[0]) / 2.0
        lo = min(max(0.0, centre - width / 2.0), self.config.lambda_max - width)
        self.arms = np.linspace(lo, lo + width, len(self.arms))
        self.grid_history.append(self.arms.tolist())
        # A restart on new arms: uniform weights, eta for the rounds of the new phase, and a feedback
        # range learned afresh (the old one was measured on other multipliers).
        self.bandit.log_w[:] = 0.0
        self.bandit.eta = self._eta(self._phase_rounds(self.round_index))
        self.feedback_lo, self.feedback_hi = np.inf, -np.inf

    # -- 4. the deployed policy -----------------------------------------------------------------
    def _store_snapshot(self) -> None:
        cfg = self.config
        if cfg.output_policy != "uniform_mixture":
            return
        stride = max(1, cfg.total_steps // cfg.mixture_snapshots)
        if self.steps_done % stride == 0:
            self.snapshots.append({k: v.clone() for k, v in self.oracle.actor.state_dict().items()})

    def begin_episode(self, episode_seed: int) -> None:
        if self.config.output_policy == "uniform_mixture" and self.snapshots:
            member = member_for_episode(episode_seed, len(self.snapshots))
            if self._deployed is None:
                self._deployed = copy.deepcopy(self.oracle.actor)
            self._deployed.load_state_dict(self.snapshots[member])

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget=None) -> np.ndarray:
        net = self._deployed if self._deployed is not None else self.oracle.actor
        x = self.oracle.normalise(on_device.states(obs, self.device).unsqueeze(0))
        return on_device.to_numpy(net(x)[0])

    def begin_episodes(self, episode_seeds) -> None:
        """A mixture member per row, drawn from its episode's seed as ``begin_episode`` draws it."""
        self.row_members = None
        self._member_nets: dict[int, torch.nn.Module] = {}  # built afresh: the snapshots may have changed
        if self.config.output_policy == "uniform_mixture" and self.snapshots:
            self.row_members = [member_for_episode(s, len(self.snapshots)) for s in episode_seeds]

    def _member_net(self, member: int) -> torch.nn.Module:
        """The actor with snapshot ``member``'s weights (built once per member and kept)."""
        nets = self._member_nets
        if member not in nets:
            nets[member] = copy.deepcopy(self.oracle.actor)
            nets[member].load_state_dict(self.snapshots[member])
        return nets[member]

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets=None, rows=None) -> np.ndarray:
        x = self.oracle.normalise(on_device.states(obs, self.device))
        members = getattr(self, "row_members", None)
        if members is None:
            net = self._deployed if self._deployed is not None else self.oracle.actor
            return on_device.to_numpy(net(x))
        rows = list(range(len(x))) if rows is None else list(rows)
        row_member = np.asarray([members[i] for i in rows])
        out = torch.empty(len(x), self.ctx.act_dim, device=x.device)
        for m in np.unique(row_member):  # one forward per mixture member present in the batch
            sel = torch.as_tensor(np.flatnonzero(row_member == m), device=x.device)
            out[sel] = self._member_net(int(m))(x[sel])
        return on_device.to_numpy(out)

    def move_tensors(self, device: torch.device) -> None:
        self.oracle.to(device)
        self.start_states = self.start_states.to(device) if self.start_states is not None else None
        self._deployed = self._deployed.to(device) if self._deployed is not None else None

    # -- checkpoint and report -------------------------------------------------------------------
    def modules(self) -> dict:
        return self.oracle.modules()

    def extra_state(self) -> dict:
        return {
            "bandit": self.bandit.state(), "eta": self.bandit.eta, "arm": self.arm, "arms": torch.as_tensor(self.arms),
            "grid_history": self.grid_history, "lam": self.lam, "round_index": self.round_index,
            "feedback_bounds": [self.feedback_lo, self.feedback_hi], "oracle_updates": self.oracle.updates,
            "obs_mean": self.oracle.obs_mean, "obs_std": self.oracle.obs_std,
            "round_log": self.round_log, "snapshots": self.snapshots,
        }

    def load_extra_state(self, state: dict) -> None:
        self.bandit.load(state["bandit"])
        self.bandit.eta = float(state["eta"])
        self.arms = np.asarray(state["arms"], dtype=np.float64)
        self.grid_history = [list(map(float, g)) for g in state["grid_history"]]
        self.arm, self.lam, self.round_index = int(state["arm"]), float(state["lam"]), int(state["round_index"])
        self.feedback_lo, self.feedback_hi = (float(x) for x in state["feedback_bounds"])
        self.oracle.updates = int(state["oracle_updates"])
        self.oracle.obs_mean, self.oracle.obs_std = state["obs_mean"], state["obs_std"]
        self.round_log = list(state["round_log"])
        self.snapshots = list(state["snapshots"])

    def report(self) -> dict:
        log = self.round_log
        stride = max(1, len(log) // 500)  # keep the stored log small: at most ~500 rounds
        played = np.bincount([r["arm"] for r in log], minlength=len(self.arms)) if log else np.zeros(len(self.arms))
        # (with the adaptive grid an index names a different lambda after each zoom)
        return {
            "arms": [float(a) for a in self.arms],
            "grid_history": self.grid_history,
            "threshold_per_step": self.threshold,
            "kappa_discounted": self.kappa_disc,
            "time_limits": self.budget.time_limits,
            # The multipliers as they weigh costs against the raw (unscaled) rewards of the task.
            "arms_raw_reward_units": [float(a) / self.config.reward_scale for a in self.arms],
            "eta": self.bandit.eta,
            "rounds": self.round_index,
            "final_probabilities": [float(p) for p in self.bandit.probabilities()],
            "final_lambda": self.lam,
            "arm_play_fraction": [float(x) for x in played / max(1, played.sum())],
            "round_log": log[::stride],
        }


@dataclass
class FixedLambdaConfig(O3SRLConfig):
    lambda_learner: str = doc("always 'fixed' for this baseline", "fixed")


class FixedLambda(O3SRL):
    """The O3SRL oracle trained with one fixed multiplier, arms[fixed_arm], for the whole run (the
    rebuttal's fixed-lambda arms): measures what the bandit adds."""

    name = "fixed_lambda"
    description = "O3SRL's oracle with one fixed multiplier (arm fixed_arm of the grid) for the whole run"
    Config = FixedLambdaConfig

    def __init__(self, config: FixedLambdaConfig, ctx: TaskContext, seed: int) -> None:
        if config.lambda_learner != "fixed":
            raise ValueError("fixed_lambda: lambda_learner must stay 'fixed'; use o3srl for the others")
        super().__init__(config, ctx, seed)
