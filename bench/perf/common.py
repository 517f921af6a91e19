"""What every speed benchmark shares: random transitions of a benchmark's shapes and a line that
names the machine (the values of the data do not matter for speed; the machine line goes with
every recorded figure)."""

from __future__ import annotations

import os
import platform

import numpy as np
import torch

from o3bench.algorithms.core.sampling import TransitionData


def random_data(n: int = 50_000, obs_dim: int = 34, act_dim: int = 8, episode_len: int = 200,
                seed: int = 0, cost_rate: float = 0.2) -> TransitionData:
    """n random transitions: Gaussian states, uniform actions in [-1, 1], reward = the first state
    value, a cost on a ``cost_rate`` share of the steps, an episode every ``episode_len`` steps (time
    limits). A low rate leaves some episodes under a cost limit, which BC-Safe's filter needs."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
    timeouts = np.zeros(n, dtype=bool)
    timeouts[episode_len - 1::episode_len] = True
    return TransitionData(obs, act, obs[:, 0].copy(), (rng.random(n) < cost_rate).astype(np.float32),
                          np.roll(obs, -1, axis=0), np.zeros(n, dtype=bool), timeouts)


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """CPU model, core count, load average and torch version: what a figure was measured on."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return f"{cpu_model()}, {os.cpu_count()} cores, load average {load}, torch {torch.__version__}"
