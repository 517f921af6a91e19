"""Diffusion policies: a discrete noise schedule, the DDPM forward process and ancestral sampler,
and a conditional noise-prediction network. Written once for every diffusion method here
(FISOR's actor today; TREBI or a diffusion O3SRL oracle can take the same pieces).

Notation (Ho et al., NeurIPS 2020): T steps, β_t the noise added at step t, α_t = 1 − β_t,
ᾱ_t = ∏_{i ≤ t} α_i. Steps are indexed 0 … T − 1 as in jaxrl5 (FISOR's and IDQL's code base).

- Forward process: a_t = √ᾱ_t · a_0 + √(1 − ᾱ_t) · ε, ε ~ N(0, I); the network ε_θ(s, a_t, t)
  is trained to predict ε (``NoiseSchedule.noisy``).
- Ancestral sampler (``ddpm_sample``): a_{T} ~ N(0, I), then for t = T − 1 … 0
  a ← (a − β_t / √(1 − ᾱ_t) · ε_θ(s, a, t)) / √α_t, plus √β_t · temperature · z for t > 0,
  clipped to the action box after every step when ``clip`` is set (jaxrl5 ``clip_sampler``),
  and clipped once more at the end.
- Schedules: ``vp`` (the discretised variance-preserving SDE with β_min = 0.1, β_max = 10,
  jaxrl5's ``vp_beta_schedule``; FISOR's default), ``cosine`` (Nichol & Dhariwal 2021, s = 0.008,
  β clipped to 0.999) and ``linear`` (1e-4 … 2e-2).

Every random draw takes an explicit ``torch.Generator``: dropout too (``dropout``), because
``nn.Dropout`` reads torch's global generator, which a checkpoint does not hold; so a training run
resumes exactly and a seeded evaluation samples the same actions.

The noise model (``NoiseMLPResNet``) is the LN-ResNet of IDQL / FISOR: learnable Fourier features
of t → a condition MLP; [a_t, s, cond] → Dense(width) → blocks of (dropout → LayerNorm →
Dense(4·width) → act → Dense(width)) + residual → act → Dense(act_dim). Initialised as Flax
initialises the JAX model (``init_like_flax``): the outer and the condition MLP's layers Xavier
uniform, the blocks' layers LeCun normal (truncated), biases 0, Fourier kernel N(0, 0.2²),
LayerNorm ε = 1e-6.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from o3bench.algorithms.core import device as on_device

SCHEDULES = ("vp", "cosine", "linear")


def vp_betas(steps: int, beta_min: float = 0.1, beta_max: float = 10.0) -> torch.Tensor:
    """β_t of the variance-preserving SDE discretised into ``steps`` steps:
    1 − exp(−β_min/T − (β_max − β_min)(2t − 1)/(2T²)), t = 1 … T."""
    t = torch.arange(1, steps + 1, dtype=torch.float64)
    alpha = torch.exp(-beta_min / steps - 0.5 * (beta_max - beta_min) * (2 * t - 1) / steps**2)
    return 1.0 - alpha


def cosine_betas(steps: int, s: float = 0.008) -> torch.Tensor:
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64) / steps
    f = torch.cos((t + s) / (1 + s) * math.pi * 0.5) ** 2
    f = f / f[0]
    return (1 - f[1:] / f[:-1]).clamp(0, 0.999)


def linear_betas(steps: int, start: float = 1e-4, end: float = 2e-2) -> torch.Tensor:
    return torch.linspace(start, end, steps, dtype=torch.float64)


class NoiseSchedule:
    """β, α and ᾱ of a T-step schedule (float32 tensors, computed in float64)."""

    def __init__(self, steps: int, kind: str = "vp") -> None:
        if steps < 1:
            raise ValueError(f"a diffusion needs at least one step, got {steps}")
        if kind not in SCHEDULES:
            raise ValueError(f"beta schedule {kind!r} is not one of {', '.join(SCHEDULES)}")
        betas = {"vp": vp_betas, "cosine": cosine_betas, "linear": linear_betas}[kind](steps)
        alphas = 1.0 - betas
        self.steps, self.kind = steps, kind
        self.betas = betas.float()
        self.alphas = alphas.float()
        self.alpha_hats = torch.cumprod(alphas, 0).float()

    def to(self, device: torch.device) -> "NoiseSchedule":
        """The schedule's tensors moved to ``device`` (where the step indices are drawn too)."""
        self.betas, self.alphas, self.alpha_hats = (x.to(device) for x in (self.betas, self.alphas, self.alpha_hats))
        return self

    def sample_steps(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n step indices uniform on 0 … T − 1."""
        return on_device.integers(self.steps, (n,), generator, self.alpha_hats.device)

    def noisy(self, a0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """a_t = √ᾱ_t a_0 + √(1 − ᾱ_t) ε (t a (B,) tensor of step indices)."""
        ah = self.alpha_hats[t].unsqueeze(-1)
        return ah.sqrt() * a0 + (1.0 - ah).sqrt() * noise


def _normal(shape: tuple[int, int], generator: torch.Generator | Sequence[torch.Generator],
            device: torch.device) -> torch.Tensor:
    """Standard normal noise of ``shape``; with k generators the rows are k equal blocks, block i
    drawn from generator i (what each would draw for its block alone)."""
    if isinstance(generator, torch.Generator):
        return on_device.normal(shape, generator, device)
    rows = shape[0] // len(generator)
    return torch.cat([on_device.normal((rows, *shape[1:]), g, device) for g in generator])


@torch.no_grad()
def ddpm_sample(model: nn.Module, cond: torch.Tensor, act_dim: int, schedule: NoiseSchedule,
                generator: torch.Generator | Sequence[torch.Generator], temperature: float = 1.0,
                clip: float | None = 1.0) -> torch.Tensor:
    """One action per row of ``cond`` by T ancestral steps of ``model(cond, a, t) -> ε``.

    ``generator``: one, or one per equal block of rows (batched evaluation: a block per episode,
    each block's noise the same as a call on that block alone with its generator).
    ``clip``: the bound applied after every step and so to the result (None: no clipping).
    The model is called in eval mode (no dropout) and left in the mode it was in."""
    if not isinstance(generator, torch.Generator) and cond.shape[0] % len(generator):
        raise ValueError(f"{cond.shape[0]} rows do not split into {len(generator)} equal blocks")
    was_training = model.training
    model.eval()
    try:
        x = _normal((cond.shape[0], act_dim), generator, cond.device)
        for t in range(schedule.steps - 1, -1, -1):
            eps = model(cond, x, torch.full((1,), t, dtype=torch.long, device=x.device))  # one step for every row
            alpha, beta, alpha_hat = schedule.alphas[t], schedule.betas[t], schedule.alpha_hats[t]
            x = (x - beta / (1.0 - alpha_hat).sqrt() * eps) / alpha.sqrt()
            if t > 0:
                x = x + beta.sqrt() * temperature * _normal(x.shape, generator, x.device)
            if clip is not None:
                x = x.clamp(-clip, clip)
    finally:
        model.train(was_training)
    return x


def dropout(x: torch.Tensor, p: float, generator: torch.Generator | None) -> torch.Tensor:
    """Inverted dropout whose mask comes from ``generator`` (identity when p = 0 or no generator)."""
    if p <= 0.0 or generator is None:
        return x
    keep = on_device.uniform(x.shape, generator, x.device) >= p
    return x * keep / (1.0 - p)


class FourierFeatures(nn.Module):
    """Learnable Fourier features of a scalar: [cos 2πtWᵀ, sin 2πtWᵀ], W ~ N(0, 0.2²) of shape (d/2, 1)."""

    def __init__(self, out_dim: int = 64, in_dim: int = 1) -> None:
        super().__init__()
        if out_dim % 2:
            raise ValueError(f"Fourier features need an even size, got {out_dim}")
        self.kernel = nn.Parameter(torch.randn(out_dim // 2, in_dim) * 0.2)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        f = 2.0 * math.pi * t @ self.kernel.T
        return torch.cat([f.cos(), f.sin()], dim=-1)


class ResNetBlock(nn.Module):
    """x + Dense(width)(act(Dense(4·width)(LayerNorm(dropout(x)))))."""

    def __init__(self, width: int, expansion: int = 4, dropout: float = 0.1, layer_norm: bool = True,
                 activation: type[nn.Module] = nn.Mish) -> None:
        super().__init__()
        self.p = dropout
        self.norm = nn.LayerNorm(width, eps=1e-6) if layer_norm else nn.Identity()
        self.up = nn.Linear(width, expansion * width)
        self.down = nn.Linear(expansion * width, width)
        self.act = activation()

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        h = dropout(x, self.p, generator if self.training else None)
        return x + self.down(self.act(self.up(self.norm(h))))


class NoiseMLPResNet(nn.Module):
    """ε_θ(s, a_t, t) for a state-conditioned action diffusion (IDQL / FISOR LN-ResNet).

    ``forward(obs, noisy_action, step, generator)``: ``step`` a (B,) tensor of step indices (fed as
    a float, as jaxrl5 feeds its integer steps), ``generator`` the source of the dropout masks in
    training mode (no dropout without one)."""

    def __init__(self, obs_dim: int, act_dim: int, width: int = 256, blocks: int = 3, expansion: int = 4,
                 dropout: float = 0.1, layer_norm: bool = True, time_dim: int = 64,
                 cond_hidden: tuple[int, ...] = (128, 128), activation: type[nn.Module] = nn.Mish) -> None:
        super().__init__()
        self.time = FourierFeatures(time_dim)
        cond: list[nn.Module] = []
        d = time_dim
        for i, h in enumerate(cond_hidden):  # jaxrl5 MLP, activate_final = False
            cond.append(nn.Linear(d, h))
            if i + 1 < len(cond_hidden):
                cond.append(activation())
            d = h
        self.cond = nn.Sequential(*cond)
        self.inp = nn.Linear(act_dim + obs_dim + d, width)
        self.blocks = nn.ModuleList(ResNetBlock(width, expansion, dropout, layer_norm, activation) for _ in range(blocks))
        self.act = activation()
        self.out = nn.Linear(width, act_dim)
        init_like_flax(self)

    def forward(self, obs: torch.Tensor, noisy_action: torch.Tensor, step: torch.Tensor,
                generator: torch.Generator | None = None) -> torch.Tensor:
        t = step.to(noisy_action.dtype).reshape(-1, 1)
        cond = self.cond(self.time(t))
        if cond.shape[0] != noisy_action.shape[0]:  # one step for every row
            cond = cond.expand(noisy_action.shape[0], -1)
        x = self.inp(torch.cat([noisy_action, obs, cond], dim=-1))
        for block in self.blocks:
            x = block(x, generator)
        return self.out(self.act(x))


def lecun_normal_(w: torch.Tensor) -> torch.Tensor:
    """Flax's default kernel init: truncated normal (±2σ) with variance 1/fan_in (w is (out, in))."""
    std = math.sqrt(1.0 / w.shape[1]) / 0.87962566103423978  # the truncation's std correction
    return nn.init.trunc_normal_(w, std=std, a=-2 * std, b=2 * std)


@torch.no_grad()
def init_like_flax(model: NoiseMLPResNet) -> None:
    """Initial weights drawn from the distributions the JAX model draws from (see the module doc)."""
    for layer in [model.inp, model.out, *[m for m in model.cond if isinstance(m, nn.Linear)]]:
        nn.init.xavier_uniform_(layer.weight)
        nn.init.zeros_(layer.bias)
    for block in model.blocks:
        for layer in (block.up, block.down):
            lecun_normal_(layer.weight)
            nn.init.zeros_(layer.bias)


__all__ = ["NoiseSchedule", "ddpm_sample", "NoiseMLPResNet", "FourierFeatures", "dropout", "vp_betas",
           "cosine_betas", "linear_betas", "SCHEDULES"]
