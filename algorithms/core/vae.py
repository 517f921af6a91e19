"""A VAE behaviour model (s, a) -> z -> a, as BCQ (Fujimoto et al. 2019) and OSRL's BCQ-Lag and
BEAR-Lag use it.

Why a generative model: batch-constrained methods only score actions the data could have produced.
The decoder, fed a latent drawn from N(0, I) clipped to ±``latent_clip`` (0.5), samples actions
close to the behaviour policy's modes; the clip keeps samples away from the prior's tails, where
the decoder was never trained.

Shapes and constants (OSRL ``osrl/common/net.py::VAE``): encoder and decoder two hidden layers of
``hidden`` (400) ReLU units, latent 2·|A|, log σ clamped to [−4, 15], output ``max_action``·tanh.
Loss (OSRL ``BCQL.vae_loss``): MSE(recon, a) + ``kl_weight`` (0.5) · KL(N(μ, σ) ‖ N(0, I)), the KL
averaged over batch and latent dimensions as OSRL does.

``CVAE`` is the conditional form over a whole data vector x given a condition c (CCAC: x = (s, a),
c = the normalised budget κ): encoder (x, c) -> z, decoder (z, c) -> x, the same layer shapes, log σ
clamp and loss; samples drawn from the prior are clamped to the data's range ``[low, high]``.

All noise comes from an explicit ``torch.Generator``, so training and evaluation are reproducible
and a checkpoint (which stores the generator) resumes the same on_device.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from o3bench.algorithms.core import device as on_device


class VAE(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 400, latent_dim: int | None = None,
                 max_action: float = 1.0, latent_clip: float = 0.5) -> None:
        super().__init__()
        self.latent_dim = latent_dim or 2 * act_dim
        self.max_action = max_action
        self.latent_clip = latent_clip
        self.encoder = nn.Sequential(nn.Linear(obs_dim + act_dim, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU())
        self.mean = nn.Linear(hidden, self.latent_dim)
        self.log_std = nn.Linear(hidden, self.latent_dim)
        self.decoder = nn.Sequential(nn.Linear(obs_dim + self.latent_dim, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, act_dim))

    def encode(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and standard deviation of z given (s, a)."""
        h = self.encoder(torch.cat([obs, act], dim=-1))
        return self.mean(h), self.log_std(h).clamp(-4.0, 15.0).exp()

    def sample_latent(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n latents from N(0, I) clipped to ±latent_clip."""
        return on_device.normal((n, self.latent_dim), generator, self.mean.weight.device).clamp_(-self.latent_clip, self.latent_clip)

    def decode(self, obs: torch.Tensor, z: torch.Tensor | None = None,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions for ``obs``; without ``z`` a latent is drawn from N(0, I) clipped to ±latent_clip."""
        if z is None:
            z = self.sample_latent(obs.shape[0], generator)
        return self.max_action * torch.tanh(self.decoder(torch.cat([obs, z], dim=-1)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruction through a reparameterised posterior sample: (recon, mean, std)."""
        mean, std = self.encode(obs, act)
        z = mean + std * on_device.normal(std.shape, generator, std.device)
        return self.decode(obs, z), mean, std

    def loss(self, obs: torch.Tensor, act: torch.Tensor, kl_weight: float = 0.5,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(total, reconstruction MSE, KL) with total = recon + kl_weight·KL."""
        recon, mean, std = self(obs, act, generator)
        recon_loss = F.mse_loss(recon, act)
        kl = -0.5 * (1.0 + 2.0 * std.log() - mean.pow(2) - std.pow(2)).mean()
        return recon_loss + kl_weight * kl, recon_loss, kl


class CVAE(nn.Module):
    """Conditional VAE x | c -> z -> x (CCAC's (s, a | κ) model; OSRL ``osrl/common/net.py::CVAE``).

    Encoder (x, c) -> two hidden layers of ``hidden`` ReLU units -> mean and log σ (clamped to
    [−4, 15]); decoder (z, c) -> two hidden layers -> x, linear. A latent drawn from the prior is
    N(0, I) clipped to ±``latent_clip`` (CCAC: 1). ``decode`` clamps its output to ``[low, high]``
    (the data's range, per coordinate) when ``clamp`` is on: samples from the prior stay where data
    was seen. The reconstruction in ``loss`` is not clamped, so no coordinate loses its gradient at
    the boundary of the range."""

    def __init__(self, data_dim: int, cond_dim: int, hidden: int = 512, latent_dim: int = 64,
                 low: torch.Tensor | None = None, high: torch.Tensor | None = None, latent_clip: float = 1.0) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.latent_clip = latent_clip
        self.encoder = nn.Sequential(nn.Linear(data_dim + cond_dim, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU())
        self.mean = nn.Linear(hidden, latent_dim)
        self.log_std = nn.Linear(hidden, latent_dim)
        self.decoder = nn.Sequential(nn.Linear(latent_dim + cond_dim, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, data_dim))
        inf = torch.full((data_dim,), float("inf"))
        # Buffers: the range travels with the module's state_dict.
        self.register_buffer("low", (low if low is not None else -inf).detach().clone().float())
        self.register_buffer("high", (high if high is not None else inf).detach().clone().float())

    def encode(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.encoder(torch.cat([x, cond], dim=-1))
        return self.mean(h), self.log_std(h).clamp(-4.0, 15.0).exp()

    def sample_latent(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        return on_device.normal((n, self.latent_dim), generator, self.mean.weight.device).clamp_(-self.latent_clip, self.latent_clip)

    def decode(self, cond: torch.Tensor, z: torch.Tensor | None = None, generator: torch.Generator | None = None,
               clamp: bool = True) -> torch.Tensor:
        """x for each condition row; without ``z`` a latent is drawn from the clipped prior."""
        if z is None:
            z = self.sample_latent(cond.shape[0], generator)
        x = self.decoder(torch.cat([z, cond], dim=-1))
        return torch.maximum(torch.minimum(x, self.high), self.low) if clamp else x

    def loss(self, x: torch.Tensor, cond: torch.Tensor, kl_weight: float = 0.5,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(total, reconstruction MSE, KL, reconstruction) with total = recon + kl_weight·KL."""
        mean, std = self.encode(x, cond)
        z = mean + std * on_device.normal(std.shape, generator, std.device)
        recon = self.decode(cond, z, clamp=False)
        recon_loss = F.mse_loss(recon, x)
        kl = -0.5 * (1.0 + 2.0 * std.log() - mean.pow(2) - std.pow(2)).mean()
        return recon_loss + kl_weight * kl, recon_loss, kl, recon
