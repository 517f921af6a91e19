"""Le, Voloshin & Yue 2019, "Batch Policy Learning under Constraints" (ICML), in o3bench's terms.

The same Lagrangian game as O3SRL, max_pi min_{lambda >= 0} L(pi, lambda) = V_r(pi) - lambda (V_c(pi) - kappa),
solved with off-policy evaluation (Le et al.'s Algorithm 2, their costs read as negated rewards):

1. Each round t, a best response pi_t to lambda_t: the offline RL oracle (O3SRL's, TD3+BC by
   default, warm-started) on the relabelled reward r - lambda_t (c - threshold).        (``_oracle_phase``)
2. Fitted Q evaluation of V_r(pi_t) and V_c(pi_t) on the dataset, read at its
   episode-start states (the OPE step).                                                (``_fqe_phase``)
3. lambda by exponentiated gradient on the l1 ball of radius B, with a phantom
   coordinate whose gradient is 0: w <- B w exp(eta (g_c, 0)) / sum(...), g_c = V_c - kappa. (``eg_step``)
4. Stop when the duality gap L(BR(lambda_bar), lambda_bar) - min_lambda L(pi_bar, lambda)
   falls below epsilon; BR(lambda_bar) is a second oracle call with its own FQE (Le et al.'s
   2 oracle calls and 4 evaluations per round).                                        (``duality_gap``)
5. Output the uniform mixture of pi_1..pi_t, one member drawn per episode from the
   episode's seed (or the last iterate, a switch).                                     (``begin_episode``)

Constants from Le et al. (reference/algorithms.md section 13): epsilon = 0.01, at most 100 rounds,
eta_EG = 0.01 (their continuous-control, car-racing, setting). Departures, each a switch: B defaults
to O3SRL's lambda_max (5) rather than Le et al.'s 30, so both methods search the same lambda range
on the same oracle; FQE is warm-started across rounds (Le et al. fit it afresh per policy) because
at an equal gradient budget a cold FQE gets a few hundred steps per policy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from o3bench.algorithms.base import Algorithm, BaseConfig, TaskContext, doc
from o3bench.algorithms.core import device as on_device
from o3bench.algorithms.core.budget import THRESHOLD_MAPPINGS, TIME_LIMITS, CostThreshold, cost_threshold, horizon_discount
from o3bench.algorithms.core.fqe import FittedQEvaluation
from o3bench.algorithms.core.mixture import PolicyMixture
from o3bench.algorithms.o3srl.oracles import ORACLES, build_oracle, lagrangian_actor_weights, lagrangian_signals
from o3bench.algorithms.core.sampling import Batch, TransitionData
from o3bench.algorithms.o3srl import O3SRLConfig
from o3bench.tasks.spec import normalized_cost

GAP_RESPONSES = ("oracle", "iterates")
OUTPUTS = ("mixture", "last_iterate")


def _o3srl_option(name: str):
    """O3SRL's option ``name`` (default and help): the oracle is configured as O3SRL configures it."""
    f = {f.name: f for f in dataclasses.fields(O3SRLConfig)}[name]
    return dataclasses.field(default=f.default, metadata=f.metadata)


@dataclass
class Le2019Config(BaseConfig):
    rounds: int = doc("T: outer rounds at most (Le et al. stop at 100); each takes total_steps / rounds "
                      "gradient steps when match_budget is on", 100)
    match_budget: bool = doc("split total_steps (O3SRL's budget) over the rounds: each round's steps go "
                             "oracle_share to the best responses and the rest to FQE; off: oracle_steps and "
                             "fqe_steps per call as given, and total_steps must equal their sum over the rounds", True)
    oracle_share: float = doc("share of a round's steps for the oracle calls (Le et al. give FQI and FQE "
                              "equal epochs)", 0.5)
    oracle_steps: int = doc("gradient steps per oracle call when match_budget is off", 250)
    fqe_steps: int = doc("gradient steps per FQE call (both values at once) when match_budget is off", 250)
    lambda_bound: float = doc("B: lambda lives on [0, B] (the l1 ball with the phantom coordinate); O3SRL's "
                              "lambda_max by default, Le et al. used 30", 5.0)
    eg_eta: float = doc("exponentiated-gradient step on the discounted cost excess V_c - kappa (Le et al.'s "
                        "car racing: 0.01)", 0.01)
    gap_epsilon: float = doc("stop when the duality gap falls below this (Le et al.: 0.01); 0 never stops", 0.01)
    gap_best_response: str = doc("L(BR(lambda_bar), lambda_bar) in the gap: oracle (a second warm-started oracle "
                                 "on lambda_bar and its FQE, as Le et al.) or iterates (the best estimated "
                                 "Lagrangian among the rounds' policies: no extra oracle call, a smaller gap)",
                                 "oracle")
    output_policy: str = doc("mixture (uniform over the rounds' policies, one drawn per episode) or "
                             "last_iterate", "mixture")
    fqe_warm_start: bool = doc("keep the FQE networks across rounds (off: fit each policy afresh, as Le et al.)",
                               True)
    max_start_states: int = doc("at most this many episode-start states (an evenly spaced subset) for FQE's "
                                "V at the initial states", 2048)
    oracle: str = _o3srl_option("oracle")
    critic_mode: str = _o3srl_option("critic_mode")
    time_limits: str = _o3srl_option("time_limits")
    threshold_mapping: str = _o3srl_option("threshold_mapping")
    cost_target_twin: str = _o3srl_option("cost_target_twin")
    cost_read_twin: str = _o3srl_option("cost_read_twin")
    bc_normaliser: str = _o3srl_option("bc_normaliser")
    reward_scale: float = _o3srl_option("reward_scale")
    state_norm: bool = _o3srl_option("state_norm")
    hidden: int = _o3srl_option("hidden")
    lr: float = _o3srl_option("lr")
    tau: float = _o3srl_option("tau")
    policy_noise: float = _o3srl_option("policy_noise")
    noise_clip: float = _o3srl_option("noise_clip")
    policy_freq: int = _o3srl_option("policy_freq")
    alpha: float = _o3srl_option("alpha")
    expectile: float = _o3srl_option("expectile")
    beta: float = _o3srl_option("beta")
    iql_actor: str = _o3srl_option("iql_actor")
    iql_feedback: str = _o3srl_option("iql_feedback")
    iql_cost_expectile: str = _o3srl_option("iql_cost_expectile")

    def validate(self) -> None:
        super().validate()
        for name, value, allowed in (("gap_best_response", self.gap_best_response, GAP_RESPONSES),
                                     ("output_policy", self.output_policy, OUTPUTS),
                                     ("oracle", self.oracle, tuple(ORACLES)),
                                     ("critic_mode", self.critic_mode, ("single", "separate")),
                                     ("time_limits", self.time_limits, TIME_LIMITS),
                                     ("threshold_mapping", self.threshold_mapping, THRESHOLD_MAPPINGS)):
            if value not in allowed:
                raise ValueError(f"le2019: {name} = {value!r} is not one of {', '.join(allowed)}")
        if self.oracle.startswith("torchrl") and self.critic_mode != "single":
            raise ValueError(f"le2019: oracle {self.oracle!r} trains one critic; set critic_mode = 'single'")
        if self.rounds < 1 or self.lambda_bound <= 0 or self.eg_eta < 0 or self.gap_epsilon < 0:
            raise ValueError("le2019: rounds must be >= 1, lambda_bound > 0, eg_eta >= 0 and gap_epsilon >= 0")
        if not 0.0 < self.oracle_share < 1.0:
            raise ValueError(f"le2019: oracle_share must be in (0, 1), got {self.oracle_share}")
        if self.max_start_states < 1:
            raise ValueError("le2019: max_start_states must be >= 1")
        oracle_steps, fqe_steps = self.phase_steps()
        if oracle_steps < 1 or fqe_steps < 1:
            raise ValueError(f"le2019: {self.total_steps} total steps over {self.rounds} rounds leave "
                             f"{oracle_steps} oracle and {fqe_steps} FQE steps per call; raise total_steps or "
                             "lower rounds")
        needed = self.rounds * self.calls() * (oracle_steps + fqe_steps)
        if not self.match_budget and needed != self.total_steps:
            raise ValueError(f"le2019: with match_budget off the rounds take {needed} gradient steps; set "
                             f"total_steps = {needed} (or switch match_budget on)")

    def calls(self) -> int:
        """Oracle calls (each with its FQE) per round: the round's best response, and BR(lambda_bar)."""
        return 2 if self.gap_best_response == "oracle" else 1

    def phase_steps(self) -> tuple[int, int]:
        """(gradient steps per oracle call, per FQE call)."""
        if not self.match_budget:
            return self.oracle_steps, self.fqe_steps
        per_call = self.total_steps // (self.rounds * self.calls())
        oracle = int(round(per_call * self.oracle_share))
        return oracle, per_call - oracle


def eg_step(weights: np.ndarray, gradient: float, eta: float, bound: float) -> np.ndarray:
    """Exponentiated gradient on (lambda, phantom), the l1 ball of radius ``bound``: the phantom's
    gradient is 0, so mass moves to lambda while the cost exceeds the limit and back otherwise."""
    w = weights / bound * np.exp(eta * np.array([gradient, 0.0]))
    return bound * w / w.sum()


def duality_gap(best_response_value: float, mixture_reward: float, mixture_cost: float, kappa: float,
                bound: float) -> float:
    """max_pi L(pi, lambda_bar) - min_{0 <= lambda <= B} L(pi_bar, lambda), L = V_r - lambda (V_c - kappa):
    the inner minimum is linear in lambda, so B at a violated limit and 0 otherwise."""
    return best_response_value - (mixture_reward - bound * max(0.0, mixture_cost - kappa))


class Le2019(Algorithm):
    """See the module docstring; ``o3bench algorithms --json`` lists the switches."""

    name = "le2019"
    description = ("Le, Voloshin & Yue (ICML 2019): best responses by O3SRL's oracle, FQE of V_r and V_c, "
                   "exponentiated gradient on lambda, duality-gap stop; the mixture of the rounds' policies")
    Config = Le2019Config
    devices = ("cpu", "cuda")  # every tensor follows the networks (the contract check "device")
    contract_options = {"rounds": 1, "total_steps": 8}  # two oracle calls and their FQE in 8 steps

    def __init__(self, config: Le2019Config, ctx: TaskContext, seed: int) -> None:
        super().__init__(config, ctx, seed)
        cfg = self.config
        self.budget: CostThreshold = cost_threshold(ctx.cost_limit, cfg.gamma, ctx.episode_len, cfg.time_limits,
                                                    cfg.threshold_mapping)
        self.oracle_steps, self.fqe_steps = cfg.phase_steps()
        phases = [("oracle", self.oracle_steps), ("fqe", self.fqe_steps)]
        if cfg.gap_best_response == "oracle":
            phases += [("gap_oracle", self.oracle_steps), ("gap_fqe", self.fqe_steps)]
        self.phases = phases
        self.round_steps = sum(n for _, n in phases)
        self.critic_names = (["shaped"] if cfg.critic_mode == "single" else ["reward", "cost"])
        self.weights = np.full(2, cfg.lambda_bound / 2.0)  # (lambda, phantom): Le et al.'s uniform start
        self.lam_played: list[float] = []
        self.estimates: list[dict[str, float]] = []  # FQE's (reward, cost) of each round's policy
        self.round_log: list[dict] = []
        self.steps_in_round = 0
        self.gradient_steps = 0
        self.stopped_at: int | None = None
        self.members: list[dict[str, torch.Tensor]] = []
        self.mixture: PolicyMixture | None = None
        self.start_states: torch.Tensor | None = None
        self.oracle = self.gap_oracle = self.gap_fqe = None  # built in prepare(), once the data statistics are known

    @property
    def lam(self) -> float:
        return float(self.weights[0])

    def lambda_bar(self) -> float:
        return float(np.mean(self.lam_played)) if self.lam_played else self.lam

    def prepare(self, data: TransitionData) -> TransitionData:
        cfg, ctx = self.config, self.ctx
        mean, std = data.obs_stats() if cfg.state_norm else (None, None)
        self.oracle = build_oracle(cfg, ctx.obs_dim, ctx.act_dim, self.critic_names, self.generator, mean, std)
        fqe_args = dict(hidden=cfg.hidden, lr=cfg.lr, gamma=cfg.gamma, tau=cfg.tau, time_limits=cfg.time_limits)
        self.fqe = FittedQEvaluation(ctx.obs_dim, ctx.act_dim, ["reward", "cost"], self.generator, mean, std, **fqe_args)
        if cfg.gap_best_response == "oracle":
            self.gap_oracle = build_oracle(cfg, ctx.obs_dim, ctx.act_dim, self.critic_names, self.generator, mean, std)
            self.gap_fqe = FittedQEvaluation(ctx.obs_dim, ctx.act_dim, ["reward", "cost"], self.generator, mean, std,
                                             **fqe_args)
        starts = data.start_indices()
        if len(starts) > cfg.max_start_states:
            starts = starts[np.linspace(0, len(starts) - 1, cfg.max_start_states).round().astype(int)]
        self.start_states = data.obs[torch.as_tensor(starts)]
        return data

    # -- one harness step: the phase of the round it falls in ------------------------------------
    def current_phase(self) -> tuple[str, int]:
        """(phase name, step within it) of the next gradient step."""
        k = self.steps_in_round
        for name, n in self.phases:
            if k < n:
                return name, k
            k -= n
        raise AssertionError("a round's steps ran past its phases")

    def update(self, batch: Batch) -> dict[str, float]:
        self.steps_done += 1
        if self.stopped_at is not None or len(self.lam_played) >= self.config.rounds and self.steps_in_round == 0:
            return {"lambda": self.lam, "stopped": 1.0}  # the gap closed (or rounds ran out): no more steps
        phase, k = self.current_phase()
        if phase in ("oracle", "gap_oracle"):
            metrics = self._oracle_phase(batch, gap=phase == "gap_oracle")
        else:
            metrics = self._fqe_phase(batch, gap=phase == "gap_fqe", first=k == 0)
        self.gradient_steps += 1
        self.steps_in_round += 1
        if phase == "fqe" and k == self.fqe_steps - 1:
            self._end_evaluation()
        if self.steps_in_round == self.round_steps:
            metrics.update(self._end_round())
        metrics["lambda"] = self.lam
        return metrics

    def _oracle_phase(self, batch: Batch, gap: bool) -> dict[str, float]:
        cfg = self.config
        oracle, lam = (self.gap_oracle, self.lambda_bar()) if gap else (self.oracle, self.lam)
        signals = lagrangian_signals(batch, self.critic_names, lam, self.budget.per_step, cfg.reward_scale)
        return self.check_finite(**oracle.update(batch, signals, lagrangian_actor_weights(cfg.critic_mode, lam)))

    def _fqe_phase(self, batch: Batch, gap: bool, first: bool) -> dict[str, float]:
        fqe, oracle = (self.gap_fqe, self.gap_oracle) if gap else (self.fqe, self.oracle)
        if first and not self.config.fqe_warm_start:
            fqe.reinitialise()
        signals = {"reward": batch.rewards * self.config.reward_scale, "cost": batch.costs}
        return self.check_finite(fqe_loss=fqe.update(batch, signals, oracle.act))

    def _end_evaluation(self) -> None:
        """pi_t is evaluated: keep it as a mixture member, then the lambda-player moves (EG)."""
        value = self.fqe.value(self.start_states, self.oracle.act)
        self.estimates.append(value)
        self.members.append({k: v.clone() for k, v in self.oracle.actor.state_dict().items()})
        self.mixture = None
        self.lam_played.append(self.lam)
        self.weights = eg_step(self.weights, value["cost"] - self.budget.value, self.config.eg_eta,
                               self.config.lambda_bound)

    def mixture_estimate(self) -> dict[str, float]:
        """FQE's value of the uniform mixture: the mean of its members' (values are linear in the mixture)."""
        return {k: float(np.mean([e[k] for e in self.estimates])) for k in ("reward", "cost")}

    def _end_round(self) -> dict[str, float]:
        cfg, kappa = self.config, self.budget.value
        lam_bar = self.lambda_bar()
        if cfg.gap_best_response == "oracle":
            v = self.gap_fqe.value(self.start_states, self.gap_oracle.act)
            best = v["reward"] - lam_bar * (v["cost"] - kappa)
        else:
            best = max(e["reward"] - lam_bar * (e["cost"] - kappa) for e in self.estimates)
        mix = self.mixture_estimate()
        gap = duality_gap(best, mix["reward"], mix["cost"], kappa, cfg.lambda_bound)
        t = len(self.lam_played)
        self.round_log.append({"round": t - 1, "step": self.gradient_steps, "lambda_played": self.lam_played[-1],
                               "lambda_next": self.lam, "lambda_bar": lam_bar, "fqe_reward": self.estimates[-1]["reward"],
                               "fqe_cost": self.estimates[-1]["cost"], "gap": gap})
        self.steps_in_round = 0
        if gap < cfg.gap_epsilon:
            self.stopped_at = t
        return {"gap": gap}

    # -- the deployed policy ---------------------------------------------------------------------
    def _policy(self) -> PolicyMixture:
        if self.mixture is None:
            members = self.members if self.config.output_policy == "mixture" else self.members[-1:]
            self.mixture = PolicyMixture(self.oracle.actor, members)
        return self.mixture

    def begin_episode(self, episode_seed: int) -> None:
        self.episode_member = self._policy().member_for(episode_seed)

    def begin_episodes(self, episode_seeds) -> None:
        self.row_members = [self._policy().member_for(s) for s in episode_seeds]

    @torch.no_grad()
    def act(self, obs: np.ndarray, budget=None) -> np.ndarray:
        x = self.oracle.normalise(on_device.states(obs, self.device).unsqueeze(0))
        member = getattr(self, "episode_member", None)
        return on_device.to_numpy(self._policy().act(x, [0 if member is None else member])[0])

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, budgets=None, rows=None) -> np.ndarray:
        x = self.oracle.normalise(on_device.states(obs, self.device))
        members = getattr(self, "row_members", None) or [0] * len(x)
        rows = list(range(len(x))) if rows is None else list(rows)
        return on_device.to_numpy(self._policy().act(x, [members[i] for i in rows]))

    def move_tensors(self, device: torch.device) -> None:
        for learner in (self.oracle, self.fqe, self.gap_oracle, self.gap_fqe):
            if learner is not None:
                learner.to(device)
        self.start_states = self.start_states.to(device) if self.start_states is not None else None
        self.mixture = None  # rebuilt from the moved actor

    # -- checkpoint and report -------------------------------------------------------------------
    def modules(self) -> dict:
        mods = {f"oracle_{k}": m for k, m in self.oracle.modules().items()} | self.fqe.modules("fqe")
        if self.gap_oracle is not None:
            mods |= {f"gap_oracle_{k}": m for k, m in self.gap_oracle.modules().items()} | self.gap_fqe.modules("gap_fqe")
        return mods

    def extra_state(self) -> dict:
        return {"weights": torch.as_tensor(self.weights), "lam_played": self.lam_played, "estimates": self.estimates,
                "round_log": self.round_log, "steps_in_round": self.steps_in_round,
                "gradient_steps": self.gradient_steps, "stopped_at": -1 if self.stopped_at is None else self.stopped_at,
                "members": self.members, "obs_mean": self.oracle.obs_mean, "obs_std": self.oracle.obs_std,
                "updates": [self.oracle.updates, self.gap_oracle.updates if self.gap_oracle is not None else 0]}

    def load_extra_state(self, state: dict) -> None:
        self.weights = np.asarray(state["weights"], dtype=np.float64)
        self.lam_played = [float(x) for x in state["lam_played"]]
        self.estimates = [dict(e) for e in state["estimates"]]
        self.round_log = list(state["round_log"])
        self.steps_in_round, self.gradient_steps = int(state["steps_in_round"]), int(state["gradient_steps"])
        self.stopped_at = None if int(state["stopped_at"]) < 0 else int(state["stopped_at"])
        self.members, self.mixture = list(state["members"]), None
        for oracle in (self.oracle, self.gap_oracle, getattr(self, "fqe", None), getattr(self, "gap_fqe", None)):
            if oracle is not None:
                oracle.obs_mean, oracle.obs_std = state["obs_mean"], state["obs_std"]
        self.oracle.updates = int(state["updates"][0])
        if self.gap_oracle is not None:
            self.gap_oracle.updates = int(state["updates"][1])

    def episode_scale(self, value: dict[str, float]) -> dict[str, float | None]:
        """Discounted start-state values as episode totals, the protocol's scale: raw reward units
        (reward_scale undone) and a stationary spend over T steps, V * T / sum_t gamma^t under the
        backup in use (how algorithms.core.budget ties kappa to its threshold value)."""
        T = self.ctx.episode_len
        per_value = T / horizon_discount(self.config.gamma, T, self.config.time_limits)
        ret, cost = value["reward"] / self.config.reward_scale * per_value, value["cost"] * per_value
        lo_hi = self.ctx.reward_range
        return {"episode_return": ret, "episode_cost": cost,
                "normalized_reward": (ret - lo_hi[0]) / (lo_hi[1] - lo_hi[0]) if lo_hi else None,
                "normalized_cost": normalized_cost(cost, self.ctx.cost_limit)}

    def report(self) -> dict:
        cfg = self.config
        final = None
        if self.estimates:
            value = self.mixture_estimate() if cfg.output_policy == "mixture" else self.estimates[-1]
            final = {"discounted": value, **self.episode_scale(value)}
        stride = max(1, len(self.round_log) // 500)
        return {
            "budget": {"total_steps": cfg.total_steps, "rounds": cfg.rounds, "oracle_calls_per_round": cfg.calls(),
                       "oracle_steps_per_call": self.oracle_steps, "fqe_steps_per_call": self.fqe_steps,
                       "steps_per_round": self.round_steps, "gradient_steps_used": self.gradient_steps,
                       "match_budget": cfg.match_budget},
            "threshold": self.budget.as_dict(),
            "rounds_done": len(self.lam_played), "stopped_at_round": self.stopped_at,
            "final_lambda": self.lam, "lambda_bar": self.lambda_bar(), "mixture_members": len(self.members),
            "fqe_final": final,
            "round_log": self.round_log[::stride],
        }
