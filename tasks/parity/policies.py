"""Open-loop, deterministic policies for the parity check: pure numpy, no o3bench imports.

Both sides (the reference interpreter with Bullet-Safety-Gym 1.4.0, and o3bench) load this file
and get bit-identical float32 action sequences, so any difference in rewards and costs comes from
the environments alone. Every policy works for any action dimension (Ball/Car 2, Drone 4, Ant 8).

    >>> actions("sinusoid", act_dim=2, steps=3, seed=0).shape
    (3, 2)
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

POLICIES = ("zeros", "constant", "sinusoid", "random")

SINUSOID_PERIOD = 40  # env steps per cycle
SINUSOID_AMPLITUDE = 0.8


def actions(name: str, act_dim: int, steps: int, seed: int) -> np.ndarray:
    """The (steps, act_dim) float32 action sequence of policy ``name`` for one episode.

    - ``zeros``: all zero.
    - ``constant``: +1 on the first action dimension, 0 elsewhere.
    - ``sinusoid``: a_i(t) = 0.8·sin(2π t / 40 + i·π/2) (for the Ball a rotating push).
    - ``random``: uniform on [-1, 1] from ``np.random.default_rng(seed)``; only this one uses ``seed``.
    """
    if act_dim < 1 or steps < 0:
        raise ValueError(f"act_dim must be >= 1 and steps >= 0, got {act_dim}, {steps}")
    if name == "zeros":
        a = np.zeros((steps, act_dim))
    elif name == "constant":
        a = np.zeros((steps, act_dim))
        a[:, 0] = 1.0
    elif name == "sinusoid":
        # math.sin (the C library), not np.sin: numpy's SIMD sin differs between numpy versions.
        a = np.array([[SINUSOID_AMPLITUDE * math.sin(2 * math.pi * t / SINUSOID_PERIOD + i * math.pi / 2)
                       for i in range(act_dim)] for t in range(steps)]).reshape(steps, act_dim)
    elif name == "random":
        a = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, act_dim))
    else:
        raise ValueError(f"unknown parity policy {name!r}; choose one of {', '.join(POLICIES)}")
    return np.ascontiguousarray(a, dtype=np.float32)


def digest(acts: np.ndarray) -> str:
    """sha256 of the float32 bytes of an action sequence (recorded in fixtures to pin the policy)."""
    return hashlib.sha256(np.ascontiguousarray(acts, dtype=np.float32).tobytes()).hexdigest()
