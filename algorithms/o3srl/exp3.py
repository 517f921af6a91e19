"""Online learners over a finite set of arms: EXP3 (bandit feedback) and Hedge (full information).

Losses are in [0, 1]. EXP3 (Auer et al. 2002): p = (1 - gamma) w / sum(w) + gamma / K; play
k ~ p; importance-weighted loss l / p_k for the played arm; w_k <- w_k exp(-eta l_hat_k).
Weights are kept in log space so long runs do not underflow.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def theory_eta(num_arms: int, rounds: int, variant: str = "theory", full_information: bool = False) -> float:
    """EXP3's sqrt(2 ln K / (K R)) ("theory", the default) or sqrt(ln K / (K R)) ("theory_half").

    With ``full_information`` (Hedge, every arm's loss seen each round) the 1/K factor goes: Hedge's
    rate is sqrt(2 ln K / R) (or sqrt(ln K / R)); EXP3's 1/K pays for the importance weighting a
    bandit needs, and would make Hedge sqrt(K) times too slow.
    """
    k, r = max(num_arms, 2), max(rounds, 1)
    c = 2.0 if variant == "theory" else 1.0
    return math.sqrt(c * math.log(k) / ((1 if full_information else k) * r))


class Exp3:
    def __init__(self, num_arms: int, eta: float, exploration: float = 0.0) -> None:
        if num_arms < 1:
            raise ValueError("EXP3 needs at least one arm")
        if not 0.0 <= exploration <= 1.0:
            raise ValueError(f"exploration must be in [0, 1], got {exploration}")
        self.k = num_arms
        self.eta = eta
        self.exploration = exploration
        self.log_w = np.zeros(num_arms)

    def probabilities(self) -> np.ndarray:
        w = np.exp(self.log_w - self.log_w.max())
        p = w / w.sum()
        return (1.0 - self.exploration) * p + self.exploration / self.k

    def draw(self, generator: torch.Generator) -> int:
        p = self.probabilities()
        u = float(torch.rand((), generator=generator, dtype=torch.float64))
        return int(min(np.searchsorted(np.cumsum(p), u, side="right"), self.k - 1))

    def update(self, arm: int, loss: float) -> None:
        """Bandit feedback: only the played arm's loss is seen."""
        p = self.probabilities()[arm]
        self.log_w[arm] -= self.eta * loss / p

    def update_full(self, losses: np.ndarray) -> None:
        """Full information (Hedge): every arm's loss is seen."""
        self.log_w -= self.eta * np.asarray(losses, dtype=np.float64)

    def state(self) -> dict:
        return {"log_w": torch.as_tensor(self.log_w)}

    def load(self, state: dict) -> None:
        self.log_w = np.asarray(state["log_w"], dtype=np.float64)
