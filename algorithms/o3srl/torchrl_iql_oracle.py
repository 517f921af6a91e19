"""IQL oracle backed by TorchRL's ``IQLLoss`` (optional: ``pip install 'o3bench[torchrl]'``).

The same interface as ``algorithms.o3srl.oracles.IQLOracle`` with ``iql_actor = "gaussian"`` (update /
value / actor / normalise / modules / updates / reinitialise) and the same networks: V(s), twin
Q(s, a), and the ``GaussianActor`` (N(tanh(mlp(s)), exp(log_std)^2), a state-independent log-std
clamped to [-20, 2], deployed through its mean). TorchRL computes the losses:

- the shaped reward r - lambda (c - threshold) of each batch is written under
  ``("next", "lag_reward")`` and the loss's reward key is remapped to it with ``set_keys``;
  ``("next", "terminated")`` = ``batch.terminals``, so time-limit truncations bootstrap;
- ``temperature`` = beta (3), ``expectile`` 0.7, ``loss_function = "l2"`` (TorchRL's default is
  smooth_l1; the paper and the native oracle use MSE), TD(0) with gamma via ``make_value_estimator``;
  a ``SoftUpdate`` with tau moves the target Q nets (the only target: IQLLoss builds no target V or
  actor, as in the paper and the native oracle);
- the actor is a ``ProbabilisticTensorDictSequential``: a module writing ``loc`` and ``scale`` (the
  ``GaussianActor``'s own ``loc_scale``), then ``independent_normal`` (torch's Normal wrapped in
  Independent over the action dimension), the very distribution the native loss uses.

Definitions, read from torchrl/objectives/iql.py (0.15.0) and matched by the native oracle:
``loss_value`` = mean_b expectile weight * (min(Q1, Q2)_target(s, a) - V(s))^2, with the *target* Q
nets; ``loss_qvalue`` = sum over the two Q nets of (Q_i(s, a) - y)^2, then the mean over the batch
(mse(Q1, y) + mse(Q2, y)), y = r + gamma (1 - terminated) V(s') with V's current weights detached
(no target V); ``loss_actor`` = -mean_b min(exp(temperature (min Q_target - V(s))), 100) log pi(a|s),
V under no_grad and the target Q nets without gradients, so the advantage is detached. The three
losses are computed on the batch before any optimiser step (the native oracle also takes V(s') and
the advantage from the weights the step starts from), then V, Q and the actor each take an Adam step
and the target Q nets are soft-updated. The clip at 100 is hard-coded in TorchRL, so ``max_weight``
is not an option here.

Only one critic (the shaped reward): O3SRL's critic_mode = "single" with arm_feedback =
"lagrangian_critic" and a lambda_learner other than ogd; any other critic set is refused, and so is
``iql_actor = "deterministic"`` (IQLLoss has no deterministic-actor objective).
"""

from __future__ import annotations

import torch
from torch import nn

from o3bench.algorithms.core.networks import DeterministicActor, TwinQ, mlp, seeded_init
from o3bench.algorithms.o3srl.oracles import GaussianActor, IQLOracle, Oracle, independent_normal
from o3bench.algorithms.core.sampling import Batch
from o3bench.algorithms.o3srl.torchrl_oracle import REWARD_KEY, QHead, torchrl_batch


def import_torchrl(oracle: str):
    """TorchRL's pieces this module uses, imported on first use; a clear error when it is missing."""
    try:
        from tensordict import TensorDict
        from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential, TensorDictModule
        from torchrl.objectives import IQLLoss, SoftUpdate, ValueEstimators
    except ImportError as err:
        raise ImportError(f"oracle {oracle!r} needs TorchRL: pip install 'o3bench[torchrl]'") from err
    return (TensorDict, TensorDictModule, ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential,
            IQLLoss, SoftUpdate, ValueEstimators)


class LocScale(nn.Module):
    """obs -> (loc, scale) of a ``GaussianActor``: the module half of the TorchRL actor."""

    def __init__(self, actor: GaussianActor) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.actor.loc_scale(obs)


class TorchRLIQLOracle(Oracle):
    """IQL through TorchRL's IQLLoss; see the module docstring."""

    name = "torchrl_iql"
    cpu_only = ("its TorchRL loss modules are not moved with the networks; use oracle = 'iql' with "
                "iql_actor = 'gaussian', the same update, on other devices")
    options = IQLOracle.options

    def __init__(self, obs_dim: int, act_dim: int, critics: list[str], generator: torch.Generator,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None, *,
                 expectile: float = 0.7, beta: float = 3.0, iql_actor: str = "gaussian", iql_feedback: str = "policy_q",
                 iql_cost_expectile: str = "upper", **kwargs) -> None:
        # iql_cost_expectile: this oracle trains no cost critic (the shaped reward only), so it has no effect.
        if list(critics) != ["shaped"]:
            raise ValueError(
                f"oracle {self.name!r} trains one critic, on the shaped reward; it supports critic_mode = "
                "'single' with arm_feedback = 'lagrangian_critic' (and a lambda_learner other than ogd, which "
                f"needs a cost critic), but was asked for critics {', '.join(critics) or '(none)'}")
        if iql_actor != "gaussian":
            raise ValueError(
                f"oracle {self.name!r} trains TorchRL's stochastic IQL actor (advantage-weighted log-likelihood); "
                f"set iql_actor = 'gaussian' (got {iql_actor!r}; the native equivalent is oracle = 'iql' with "
                "iql_actor = 'gaussian')")
        (self._TensorDict, self._TensorDictModule, self._ProbModule, self._ProbSequential, self._IQLLoss,
         self._SoftUpdate, self._ValueEstimators) = import_torchrl(self.name)
        if iql_feedback not in IQLOracle.feedback_kinds:
            raise ValueError(f"iql_feedback = {iql_feedback!r} is not one of {', '.join(IQLOracle.feedback_kinds)}")
        self.expectile, self.beta, self.iql_actor, self.iql_feedback = expectile, beta, iql_actor, iql_feedback
        self.max_weight = 100.0  # hard-coded in IQLLoss.actor_loss
        super().__init__(obs_dim, act_dim, critics, generator, obs_mean, obs_std, **kwargs)

    def reinitialise(self) -> None:
        """Fresh networks, loss module, target updater and optimisers. The networks are drawn in the
        native oracle's order (actor MLP, Q1, Q2, then V), so the same generator state gives the same
        initial weights as ``IQLOracle(iql_actor="gaussian")``."""
        TensorDictModule = self._TensorDictModule
        with seeded_init(self.generator):
            self.actor = GaussianActor(DeterministicActor(self.obs_dim, self.act_dim, self.hidden).net, self.act_dim)
            twin = TwinQ(self.obs_dim, self.act_dim, self.hidden)
            self.value_net = mlp(self.obs_dim, 1, self.hidden)
        actor = self._ProbSequential(
            TensorDictModule(LocScale(self.actor), in_keys=["observation"], out_keys=["loc", "scale"]),
            self._ProbModule(in_keys=["loc", "scale"], out_keys=["action"], distribution_class=independent_normal))
        qnets = [TensorDictModule(QHead(q), in_keys=["observation", "action"], out_keys=["state_action_value"])
                 for q in (twin.q1, twin.q2)]  # a list: stacked as two independent nets, not resampled copies
        value = TensorDictModule(self.value_net, in_keys=["observation"], out_keys=["state_value"])
        self.loss = self._IQLLoss(actor, qnets, value, num_qvalue_nets=2, loss_function="l2",
                                  temperature=self.beta, expectile=self.expectile)
        self.loss.set_keys(reward=REWARD_KEY)
        self.loss.make_value_estimator(self._ValueEstimators.TD0, gamma=self.gamma)
        self.target_updater = self._SoftUpdate(self.loss, tau=self.tau)
        self.actor_opt = torch.optim.Adam(list(self.loss.actor_network_params.values(True, True)), lr=self.lr)
        self.critic_opt = torch.optim.Adam(list(self.loss.qvalue_network_params.values(True, True)), lr=self.lr)
        self.value_opt = torch.optim.Adam(list(self.loss.value_network_params.values(True, True)), lr=self.lr)

    tensordict = torchrl_batch

    def update(self, batch: Batch, signals: dict[str, torch.Tensor], actor_weights: dict[str, float]) -> dict[str, torch.Tensor]:
        """One gradient step of V, Q and the actor, then the target Q update. ``actor_weights`` must be
        {"shaped": 1} (the only critic); a zero weight (pure behaviour cloning) IQLLoss cannot express."""
        if actor_weights != {"shaped": 1.0}:
            raise ValueError(f"oracle {self.name!r} trains the actor on the shaped critic alone, got weights "
                             f"{actor_weights}")
        td = self.tensordict(batch, signals["shaped"])
        value_loss, _ = self.loss.value_loss(td)
        critic_loss, _ = self.loss.qvalue_loss(td)
        actor_loss, _ = self.loss.actor_loss(td)
        for loss, opt in ((value_loss, self.value_opt), (critic_loss, self.critic_opt), (actor_loss, self.actor_opt)):
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        self.target_updater.step()
        self.updates += 1
        return {"critic_loss": critic_loss.detach(), "value_loss": value_loss.detach(), "actor_loss": actor_loss.detach()}

    @torch.no_grad()
    def value(self, states: torch.Tensor, critic: str) -> float:
        """Mean over ``states`` (raw, unnormalised) of min(Q1, Q2)(s, pi(s)) (``iql_feedback = policy_q``,
        as the native IQL oracle) or of V(s) (``state_value``)."""
        if critic != "shaped":
            raise KeyError(f"oracle {self.name!r} has only the 'shaped' critic, not {critic!r}")
        obs = self.normalise(states)
        if self.iql_feedback == "state_value":
            return float(self.value_net(obs).mean())
        td = self._TensorDict({"observation": obs, "action": self.actor(obs)}, batch_size=[len(obs)])
        params = self.loss.qvalue_network_params
        heads = []
        for i in range(2):
            with params[i].to_module(self.loss.qvalue_network):
                heads.append(self.loss.qvalue_network(td.clone(False)).get("state_action_value").squeeze(-1))
        return float(self.twin_read(critic, *heads).mean())

    def modules(self) -> dict:
        # The loss module holds every parameter: actor, V, the stacked Q nets and their targets.
        return {"loss": self.loss, "actor_opt": self.actor_opt, "critic_opt": self.critic_opt,
                "value_opt": self.value_opt}
