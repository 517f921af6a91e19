"""Critic ensembles: N Q(s, a) heads evaluated as one batched module.

Why one module and not N MLPs: the safe-RL baselines evaluate many critics at once (BCQ-Lag four
reward and four cost heads at 10 candidate actions per state; CAPS and CCAC ensembles). Here each
layer's weights are stacked into one (N, in, out) tensor and a layer is one ``torch.baddbmm``, so
the heads' forward and backward are one kernel per layer whatever N is, the Python and dispatch
cost does not grow with N, and reward and cost heads that share an input are scored by one call.
(At BCQ-Lag's 5,120 candidate rows the products themselves dominate and the batched form runs at
the speed of N ``Linear`` stacks; docs/performance.md.) Heads share no
parameters, so a loss summed over heads trains each exactly as a separate MLP would be trained
(and one Adam over the stacked tensors equals N Adams: Adam is elementwise).

The reductions the baselines need (min, max, mean, the weighted min/max mix of BCQ, an upper
quantile) work on the stacked (N, B) output; target copies are updated by one fused
``torch._foreach_lerp_`` over all parameters instead of a Python loop of small ops.

``TwinCritic`` is the N = 2 case shaped like ``algorithms.core.networks.TwinQ`` (returns
``(q1, q2)``), so the O3SRL oracles can move onto it without touching their arithmetic.
"""

from __future__ import annotations

import copy
import math
from typing import Iterable, Sequence

import torch
from torch import nn

REDUCTIONS = ("min", "max", "mean", "mix", "quantile")


class EnsembleLinear(nn.Module):
    """N independent affine maps: (N, B, in) -> (N, B, out), one ``baddbmm``.

    Initialised like N separate ``nn.Linear`` layers: weights and biases uniform in
    ±1/sqrt(in_features) (PyTorch's default for Linear)."""

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n, self.in_features, self.out_features = n, in_features, out_features
        # Stored as (N, in, out) so that x @ W needs no transpose inside the hot loop.
        self.weight = nn.Parameter(torch.empty(n, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n, 1, out_features))
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:  # the same input for every head: a stride-0 view, no copy
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n={self.n}, in_features={self.in_features}, out_features={self.out_features}"


class CriticEnsemble(nn.Module):
    """N Q(s, a) MLPs (``layers`` hidden layers of width ``hidden``) stacked: forward -> (N, B).

    The head layout is flat; callers that think of groups (OSRL's double-Q of ``num_q`` heads per
    side, reward and cost critics in one module) reshape the leading axis, e.g. ``q.view(2, 2, 2, B)``.
    """

    def __init__(self, obs_dim: int, act_dim: int, n: int, hidden: int = 256, layers: int = 2,
                 activation: type[nn.Module] = nn.ReLU, output_activation: type[nn.Module] | None = None) -> None:
        super().__init__()
        if n < 1:
            raise ValueError(f"an ensemble needs at least one head, got n = {n}")
        self.n = n
        # e.g. nn.Softplus: heads that can only predict values >= 0 (CCAC's critics)
        self.output_activation = output_activation() if output_activation is not None else None
        dims = [obs_dim + act_dim] + [hidden] * layers
        self.hidden_layers = nn.ModuleList(EnsembleLinear(n, i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(n, dims[-1], 1)
        try:  # in place where the activation allows it: a layer's output is needed by no backward
            self.activation = activation(inplace=True)
        except TypeError:
            self.activation = activation()

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self._from_first(self.hidden_layers[0](torch.cat([obs, act], dim=-1)))

    def forward_repeated(self, states: torch.Tensor, actions: torch.Tensor, n: int) -> torch.Tensor:
        """Q at n actions per state, rows state-major (row b·n + j is (s_b, a_bj)), -> (N, B·n).

        Equal to ``forward(states.repeat_interleave(n, 0), actions)``, but the first layer's state
        part W_s·s + b is computed once per state and broadcast over its n actions: of the first
        layer's obs_dim + act_dim inputs only act_dim are paid per candidate."""
        first = self.hidden_layers[0]
        b, o = states.shape
        w_s, w_a = first.weight[:, :o], first.weight[:, o:]
        per_state = torch.baddbmm(first.bias, states.unsqueeze(0).expand(self.n, -1, -1), w_s)  # (N, B, H)
        h = torch.bmm(actions.unsqueeze(0).expand(self.n, -1, -1), w_a)  # (N, B·n, H)
        h.view(self.n, b, n, -1).add_(per_state.unsqueeze(2))
        return self._from_first(h)

    def _from_first(self, x: torch.Tensor) -> torch.Tensor:
        """The rest of the network after the first layer's affine map."""
        x = self.activation(x)
        for layer in self.hidden_layers[1:]:
            x = self.activation(layer(x))
        q = self.out(x).squeeze(-1)
        return q if self.output_activation is None else self.output_activation(q)

    # -- interchange with separate MLPs (tests; moving a TwinQ checkpoint onto the ensemble) --

    def linear_layers(self) -> list[EnsembleLinear]:
        return [*self.hidden_layers, self.out]

    def head_state(self, h: int) -> dict[str, torch.Tensor]:
        """Head ``h``'s weights named as ``networks.mlp`` names its layers ("0.weight" as (out, in),
        "0.bias", "2.weight", ...): views into the stacked tensors, not copies."""
        return {name: t for i, layer in enumerate(self.linear_layers())
                for name, t in ((f"{2 * i}.weight", layer.weight[h].T), (f"{2 * i}.bias", layer.bias[h, 0]))}

    @torch.no_grad()
    def load_from_mlps(self, mlps: Sequence[nn.Module]) -> "CriticEnsemble":
        """Copy the weights of N separate MLPs (``nn.Sequential`` of Linear and activations, as
        ``algorithms.core.networks.mlp`` builds them) into the stacked tensors."""
        if len(mlps) != self.n:
            raise ValueError(f"{len(mlps)} MLPs for an ensemble of {self.n} heads")
        for h, net in enumerate(mlps):
            linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
            mine = self.linear_layers()
            if len(linears) != len(mine):
                raise ValueError(f"MLP {h} has {len(linears)} linear layers, the ensemble {len(mine)}")
            for src, dst in zip(linears, mine):
                dst.weight[h].copy_(src.weight.T)
                dst.bias[h, 0].copy_(src.bias)
        return self

    def make_target(self) -> "CriticEnsemble":
        """A frozen copy to serve as the target network."""
        return frozen_copy(self)


class TwinCritic(CriticEnsemble):
    """Clipped double Q on the ensemble: a drop-in for ``networks.TwinQ`` (forward -> (q1, q2))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, layers: int = 2) -> None:
        super().__init__(obs_dim, act_dim, 2, hidden, layers)

    def heads(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Both heads stacked, (2, B)."""
        return super().forward(obs, act)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[override]
        q = self.heads(obs, act)
        return q[0], q[1]


def reduce_heads(q: torch.Tensor, how: str, dim: int = 0, lam: float = 0.75, quantile: float = 0.9) -> torch.Tensor:
    """Combine ensemble heads along ``dim``.

    min / max / mean; ``mix`` = lam·min + (1 − lam)·max (BCQ's soft clipped double Q, lam 0.75);
    ``quantile`` = the upper ``quantile`` of the heads (linear interpolation), a pessimistic cost
    estimate for ensembles larger than two."""
    if how == "min":
        return q.amin(dim)
    if how == "max":
        return q.amax(dim)
    if how == "mean":
        return q.mean(dim)
    if how == "mix":
        return lam * q.amin(dim) + (1.0 - lam) * q.amax(dim)
    if how == "quantile":
        return torch.quantile(q, quantile, dim=dim)
    raise ValueError(f"reduction {how!r} is not one of {', '.join(REDUCTIONS)}")


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy with gradients off (a target network)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


@torch.no_grad()
def soft_update_(targets: Iterable[nn.Module], sources: Iterable[nn.Module], tau: float) -> None:
    """Polyak update target ← (1 − tau)·target + tau·source for every parameter of every pair, as
    one fused ``_foreach_lerp_`` (one call for all modules instead of 2 small ops per tensor)."""
    t_params: list[torch.Tensor] = []
    s_params: list[torch.Tensor] = []
    for t, s in zip(targets, sources, strict=True):
        tp, sp = list(t.parameters()), list(s.parameters())
        if len(tp) != len(sp):
            raise ValueError("target and source differ in their parameters")
        t_params += tp
        s_params += sp
    torch._foreach_lerp_(t_params, s_params, tau)


def set_requires_grad(module: nn.Module, flag: bool) -> None:
    """Switch a module's parameter gradients (cheap on an ensemble: two tensors per layer)."""
    for p in module.parameters():
        p.requires_grad_(flag)


class ValueEnsemble(CriticEnsemble):
    """N state-value heads V(s) stacked like the critics (IQL's V_r and V_c, CAPS): the ensemble with
    no action input, forward(obs) -> (N, B)."""

    def __init__(self, obs_dim: int, n: int, hidden: int = 256, layers: int = 2) -> None:
        super().__init__(obs_dim, 0, n, hidden, layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return self._from_first(self.hidden_layers[0](obs))
