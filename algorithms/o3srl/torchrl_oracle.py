"""TD3+BC oracle backed by TorchRL's ``TD3BCLoss`` (optional: ``pip install 'o3bench[torchrl]'``).

The same interface as ``algorithms.o3srl.oracles.TD3BCOracle`` (update / value / actor / normalise /
modules / updates / reinitialise) and the same networks, with TorchRL computing the losses:

- the shaped reward r - lambda (c - threshold) of each batch is written under
  ``("next", "lag_reward")`` and the loss's reward key is remapped to it with ``set_keys``;
  ``("next", "terminated")`` = ``batch.terminals``, so time-limit truncations bootstrap;
- ``loss_function = "l2"`` (TorchRL's default is smooth_l1; the paper and the native oracle use MSE),
  alpha 2.5, target noise 0.2 clipped at 0.5, two Q nets, TD(0) with gamma via
  ``make_value_estimator``; a ``SoftUpdate`` with tau moves the target actor and target Q nets;
- ``qvalue_loss`` every step and ``actor_loss`` plus the target update every ``policy_freq`` steps
  (``forward`` would compute both at once, which cannot express the policy delay);
- the loss module owns the parameters (functionalised, the two Q nets stacked), so the optimisers
  and the checkpoint use ``loss.actor_network_params`` / ``loss.qvalue_network_params``. The actor's
  parameters are the same tensors as the ``DeterministicActor`` exposed as ``self.actor``.

Reductions, read from torchrl/objectives/td3_bc.py (0.15.0; the file is identical in 0.14.1) and
matched against the native oracle:
``loss_qvalue`` = sum over the two Q nets of the per-sample squared TD error, then the mean over
the batch, i.e. mse(Q1, y) + mse(Q2, y), the native ``critic_loss``; ``loss_actor`` =
mean_b(-lambda Q1(s_b, pi(s_b))) + bc_loss, with bc_loss = F.mse_loss(pi, a) (the mean over batch
*and* action dimensions, as in the native oracle and the paper) and lambda = alpha / mean|Q1|. So
the reported losses are directly comparable and are passed through unchanged. One difference:
TorchRL does not clamp mean|Q1| away from zero (the native oracle clamps at 1e-6); it only matters
when every Q value is ~0. Target noise: TorchRL draws it with ``torch.randn_like`` from the global
RNG; the adapter seeds a forked global RNG from the oracle's generator around ``qvalue_loss``, so a
run is reproducible from its seed and a checkpoint round trip continues identically.

Only one critic (the shaped reward): O3SRL's critic_mode = "single" with arm_feedback =
"lagrangian_critic" and a lambda_learner other than ogd; any other critic set is refused.
"""

from __future__ import annotations

import torch
from torch import nn

from o3bench.algorithms.core.networks import DeterministicActor, TwinQ, seeded_init
from o3bench.algorithms.o3srl.oracles import Oracle, TD3BCOracle
from o3bench.algorithms.core.sampling import Batch

REWARD_KEY = "lag_reward"  # read by the loss from ("next", REWARD_KEY)


def import_torchrl(oracle: str):
    """TorchRL's pieces this module uses, imported on first use; a clear error when it is missing."""
    try:
        from tensordict import TensorDict
        from tensordict.nn import TensorDictModule
        from torchrl.objectives import SoftUpdate, TD3BCLoss, ValueEstimators
    except ImportError as err:
        raise ImportError(f"oracle {oracle!r} needs TorchRL: pip install 'o3bench[torchrl]'") from err
    return TensorDict, TensorDictModule, TD3BCLoss, SoftUpdate, ValueEstimators


def torchrl_batch(oracle, batch: Batch, reward: torch.Tensor):
    """The batch as TorchRL reads it: normalised observations, the shaped reward under ``next``
    (the ``tensordict`` method of both TorchRL-backed oracles)."""
    terminated = (batch.not_done(oracle.time_limits) == 0).unsqueeze(-1)
    n = len(batch.actions)
    return oracle._TensorDict({
        "observation": oracle.normalise(batch.obs),
        "action": batch.actions,
        "next": oracle._TensorDict({
            "observation": oracle.normalise(batch.next_obs),
            REWARD_KEY: reward.unsqueeze(-1),
            "terminated": terminated,
            "done": terminated,
        }, batch_size=[n]),
    }, batch_size=[n])


class QHead(nn.Module):
    """Q(s, a) = mlp(cat(s, a)): one head of ``TwinQ`` with the two inputs TorchRL passes."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1))


class TorchRLTD3BCOracle(Oracle):
    """TD3+BC through TorchRL's TD3BCLoss; see the module docstring."""

    name = "torchrl_td3bc"
    cpu_only = ("TorchRL's loss draws its target noise from the global RNG of its device, which the "
                "checkpoint does not hold; use oracle = 'td3bc', the same update, on other devices")
    options = TD3BCOracle.options

    def __init__(self, obs_dim: int, act_dim: int, critics: list[str], generator: torch.Generator,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None, *,
                 policy_noise: float = 0.2, noise_clip: float = 0.5, policy_freq: int = 2, alpha: float = 2.5,
                 **kwargs) -> None:
        if list(critics) != ["shaped"]:
            raise ValueError(
                f"oracle {self.name!r} trains one critic, on the shaped reward; it supports critic_mode = "
                "'single' with arm_feedback = 'lagrangian_critic' (and a lambda_learner other than ogd, which "
                f"needs a cost critic), but was asked for critics {', '.join(critics) or '(none)'}")
        (self._TensorDict, self._TensorDictModule, self._TD3BCLoss, self._SoftUpdate,
         self._ValueEstimators) = import_torchrl(self.name)
        self.policy_noise, self.noise_clip, self.policy_freq, self.alpha = policy_noise, noise_clip, policy_freq, alpha
        super().__init__(obs_dim, act_dim, critics, generator, obs_mean, obs_std, **kwargs)

    def reinitialise(self) -> None:
        """Fresh networks, loss module, target updater and optimisers. The networks are drawn in the
        native oracle's order (actor, then Q1 and Q2), so the same generator state gives the same
        initial weights as ``TD3BCOracle``."""
        TensorDictModule = self._TensorDictModule
        with seeded_init(self.generator):
            self.actor = DeterministicActor(self.obs_dim, self.act_dim, self.hidden)
            twin = TwinQ(self.obs_dim, self.act_dim, self.hidden)
        actor = TensorDictModule(self.actor, in_keys=["observation"], out_keys=["action"])
        qnets = [TensorDictModule(QHead(q), in_keys=["observation", "action"], out_keys=["state_action_value"])
                 for q in (twin.q1, twin.q2)]  # a list: stacked as two independent nets, not resampled copies
        self.loss = self._TD3BCLoss(
            actor, qnets, bounds=(-torch.ones(self.act_dim), torch.ones(self.act_dim)), num_qvalue_nets=2,
            policy_noise=self.policy_noise, noise_clip=self.noise_clip, alpha=self.alpha, loss_function="l2")
        self.loss.set_keys(reward=REWARD_KEY)
        self.loss.make_value_estimator(self._ValueEstimators.TD0, gamma=self.gamma)
        self.target_updater = self._SoftUpdate(self.loss, tau=self.tau)
        self.actor_opt = torch.optim.Adam(list(self.loss.actor_network_params.values(True, True)), lr=self.lr)
        self.critic_opt = torch.optim.Adam(list(self.loss.qvalue_network_params.values(True, True)), lr=self.lr)

    tensordict = torchrl_batch

    def critic_loss(self, td) -> torch.Tensor:
        """TorchRL's qvalue_loss, its target noise drawn from a global RNG seeded by the oracle's generator."""
        seed = int(torch.randint(2**63 - 1, (), generator=self.generator))
        with torch.random.fork_rng(devices=[]):  # the global CPU RNG is restored afterwards
            torch.default_generator.manual_seed(seed)  # (torch.manual_seed would also touch CUDA/XPU lazily)
            loss, _ = self.loss.qvalue_loss(td)
        return loss

    def update(self, batch: Batch, signals: dict[str, torch.Tensor], actor_weights: dict[str, float]) -> dict[str, torch.Tensor]:
        """One gradient step: the critic on the shaped reward; every policy_freq steps, the actor and
        the targets. ``actor_weights`` must be {"shaped": 1} (the only critic); a zero weight would be
        pure behaviour cloning, which TD3BCLoss cannot express."""
        if actor_weights != {"shaped": 1.0}:
            raise ValueError(f"oracle {self.name!r} trains the actor on the shaped critic alone, got weights "
                             f"{actor_weights}")
        td = self.tensordict(batch, signals["shaped"])
        critic_loss = self.critic_loss(td)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        out = {"critic_loss": critic_loss.detach()}
        self.updates += 1
        if self.updates % self.policy_freq == 0:
            actor_loss, _ = self.loss.actor_loss(td)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.target_updater.step()
            out["actor_loss"] = actor_loss.detach()
        return out

    @torch.no_grad()
    def q_values(self, obs: torch.Tensor, act: torch.Tensor, target: bool = False) -> torch.Tensor:
        """(2, B): both Q nets (or their targets) on normalised observations and actions."""
        params = self.loss.target_qvalue_network_params if target else self.loss.qvalue_network_params
        td = self._TensorDict({"observation": obs, "action": act}, batch_size=[len(obs)])
        out = []
        for i in range(2):
            with params[i].to_module(self.loss.qvalue_network):
                out.append(self.loss.qvalue_network(td.clone(False)).get("state_action_value").squeeze(-1))
        return torch.stack(out)

    @torch.no_grad()
    def value(self, states: torch.Tensor, critic: str) -> float:
        """Mean over ``states`` (raw, unnormalised) of min(Q1, Q2)(s, pi(s))."""
        if critic != "shaped":
            raise KeyError(f"oracle {self.name!r} has only the 'shaped' critic, not {critic!r}")
        obs = self.normalise(states)
        return float(self.q_values(obs, self.actor(obs)).min(0).values.mean())

    def modules(self) -> dict:
        # The loss module holds every parameter: actor, stacked Q nets and both target copies.
        return {"loss": self.loss, "actor_opt": self.actor_opt, "critic_opt": self.critic_opt}
