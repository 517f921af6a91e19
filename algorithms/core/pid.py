"""PID Lagrangian multiplier (Stooke, Achiam & Abbeel 2020), in the form OSRL and FSRL use.

Why PID and not gradient ascent on λ: a plain Lagrangian multiplier is an integrator only, so it
overshoots and oscillates; a proportional term reacts at once to a violation and a derivative term
damps the rise of the cost. Each call of ``step`` reads one cost estimate (e.g. the batch mean of
Q_c(s, π(s))) and returns the multiplier:

    e  = estimate − threshold
    I  ← max(0, I + e)                     integral, clipped at 0 (no credit for being safe)
    D  = max(0, e − e_prev)                only a rising cost estimate (the threshold is fixed)
    λ  = max(0, KP·P + KI·I + KD·D),       P = max(0, e) (OSRL) or e (FSRL)

OSRL's ``LagrangianPIDController`` (BCQ-Lag, BEAR-Lag) applies the proportional gain to the
positive part of the error; FSRL's ``LagrangianOptimizer`` to the signed error. Both are here
(``positive_p``); below the threshold the integral drains and λ falls back to 0 in either form.

The state is three floats (``state_dict``), so a checkpoint resumes the controller exactly.
"""

from __future__ import annotations

import torch


class PIDLagrangian:
    """One multiplier for one constraint; ``step(estimate) -> λ``."""

    def __init__(self, kp: float, ki: float, kd: float, threshold: float, positive_p: bool = True) -> None:
        if min(kp, ki, kd) < 0:
            raise ValueError(f"PID gains must be >= 0, got ({kp}, {ki}, {kd})")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.threshold = float(threshold)
        self.positive_p = positive_p
        self.error_prev = 0.0
        self.integral = 0.0
        self.multiplier = 0.0

    def step(self, estimate: float | torch.Tensor) -> float:
        """Advance the controller by one reading of the cost estimate (a tensor is averaged)."""
        if isinstance(estimate, torch.Tensor):
            estimate = float(estimate.detach().mean())
        error = float(estimate) - self.threshold
        derivative = max(0.0, error - self.error_prev)
        self.integral = max(0.0, self.integral + error)
        self.error_prev = error
        proportional = max(0.0, error) if self.positive_p else error
        self.multiplier = max(0.0, self.kp * proportional + self.ki * self.integral + self.kd * derivative)
        return self.multiplier

    def state_dict(self) -> dict[str, float]:
        return {"error_prev": self.error_prev, "integral": self.integral, "multiplier": self.multiplier}

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.error_prev = float(state["error_prev"])
        self.integral = float(state["integral"])
        self.multiplier = float(state["multiplier"])
