"""How time limits enter the backup, and the cost threshold that follows from it: one place.

A critic's Q_c means different things under the two backups:

- ``bootstrap`` (default): only ``terminals`` stop the backup; a time-limit truncation bootstraps
  from V(s'). The critic estimates the infinite-horizon value sum_t gamma^t c_t (the episode's
  time limit is a property of the data collection, not of the task's dynamics).
- ``terminal``: ``terminals | timeouts`` stop the backup (OSRL's ``done``). The critic estimates
  the discounted sum up to the episode's end.

A cost limit kappa is an undiscounted budget per episode of T steps. Spending it evenly means
``per_step = kappa / T`` every step; the threshold *value* is that spend's discounted sum under the
same backup as the critics, so "Q_c below the threshold value" reads "episode cost below kappa" for
a policy with stationary per-step cost:

- bootstrap: value = per_step / (1 - gamma);
- terminal:  value = per_step (1 - gamma^T) / (1 - gamma), OSRL's ``qc_thres`` exactly (as read at
  an episode start, where OSRL reads it too).

A critic trained on the shifted signal c - per_step therefore crosses 0 at the same policies as
Q_c crosses the value, in either mode. Other mappings, kept for comparison with earlier runs:

- ``osrl_scaled``: per_step = kappa (1 - gamma^T) / T, OSRL's qc_thres times (1 - gamma). With
  bootstrapped critics it makes the limit kappa (1 - gamma^T): 37 % too tight at T = 100.
- ``raw``: per_step = (1 - gamma) kappa, the paper's relabelling with kappa read as a bound on the
  discounted cost value itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

TIME_LIMITS = ("bootstrap", "terminal")
THRESHOLD_MAPPINGS = ("matched", "osrl_scaled", "raw")


@dataclass(frozen=True)
class CostThreshold:
    """The per-step threshold, and its discounted value as the critics' backup sees it."""

    kappa: float
    per_step: float
    value: float
    time_limits: str

    def as_dict(self) -> dict[str, float | str]:
        return {"kappa": self.kappa, "per_step": self.per_step, "value": self.value, "time_limits": self.time_limits}


def horizon_discount(gamma: float, horizon: int, time_limits: str) -> float:
    """sum_t gamma^t over the horizon the backup sees: 1/(1-gamma), or (1-gamma^T)/(1-gamma)."""
    check_time_limits(time_limits)
    if time_limits == "terminal":
        return (1.0 - gamma**horizon) / (1.0 - gamma)
    return 1.0 / (1.0 - gamma)


def cost_threshold(kappa: float, gamma: float, horizon: int, time_limits: str = "bootstrap",
                   mapping: str = "matched") -> CostThreshold:
    """The threshold for an episode cost limit ``kappa`` over ``horizon`` steps (see the module doc)."""
    if kappa < 0:
        raise ValueError(f"cost limit must be >= 0, got {kappa}")
    if horizon < 1:
        raise ValueError(f"episode length must be >= 1, got {horizon}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    if mapping not in THRESHOLD_MAPPINGS:
        raise ValueError(f"threshold_mapping = {mapping!r} is not one of {', '.join(THRESHOLD_MAPPINGS)}")
    if mapping == "matched":
        per_step = kappa / horizon
    elif mapping == "osrl_scaled":
        per_step = kappa * (1.0 - gamma**horizon) / horizon
    else:
        per_step = (1.0 - gamma) * kappa
    return CostThreshold(float(kappa), float(per_step), float(per_step * horizon_discount(gamma, horizon, time_limits)),
                         time_limits)


def check_time_limits(time_limits: str) -> None:
    if time_limits not in TIME_LIMITS:
        raise ValueError(f"time_limits = {time_limits!r} is not one of {', '.join(TIME_LIMITS)}")


def not_done(terminals: torch.Tensor, timeouts: torch.Tensor | None, time_limits: str) -> torch.Tensor:
    """The backup's continuation mask (1.0 where the target bootstraps from s')."""
    check_time_limits(time_limits)
    if time_limits == "terminal":
        if timeouts is None:
            raise ValueError("time_limits = 'terminal' needs the batch's timeouts")
        return 1.0 - torch.maximum(terminals, timeouts)
    return 1.0 - terminals
