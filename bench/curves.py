"""Learning curves: the metrics an algorithm's ``update`` returns (losses, λ or arm, critic values),
kept as the mean over each window of ``every`` gradient steps.

Reading a metric never forces a device sync per step: a tensor metric is summed on its device
and turned into a float once per window (and at a checkpoint), so training on a GPU keeps its
pace. The recorder's state travels in the checkpoint, so a resumed training's curve is the
uninterrupted one's, points before the checkpoint included.

A record's ``curves`` (absent from records written before curves existed):
``{"every": N, "step": [N, 2N, ...], "metrics": {name: [mean over the window ending there, ...]}}``;
an entry is None where the metric was absent from that window or not finite.
"""

from __future__ import annotations

import math
from typing import Any

import torch

# About this many points per training when the cell does not name an interval: enough to read a
# curve's shape, few enough that a record stays small (100 floats per metric).
DEFAULT_POINTS = 100


def resolve_every(metrics_every: int, total_steps: int) -> int:
    """The interval in gradient steps: ``metrics_every`` if given (>= 1), else (0) the one that
    gives ``DEFAULT_POINTS`` points over ``total_steps`` (every step for shorter trainings)."""
    if metrics_every < 0:
        raise ValueError(f"metrics_every must be >= 0 (0: about {DEFAULT_POINTS} points per training), "
                         f"got {metrics_every}")
    return metrics_every if metrics_every > 0 else max(1, total_steps // DEFAULT_POINTS)


def _scalar(value: Any) -> float | torch.Tensor | None:
    """A metric as something to sum without a sync (a detached one-element tensor, or a float), or
    None for what is no number (a string, a vector)."""
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            return None
        value = value.detach().reshape(())
        return value if value.is_floating_point() else value.float()
    if isinstance(value, (bool, int, float)):
        return float(value)
    return None


class CurveRecorder:
    """Collect ``update``'s metrics step by step; ``state()`` goes into the checkpoint and
    ``CurveRecorder.from_state`` picks it up again."""

    def __init__(self, every: int) -> None:
        if every < 1:
            raise ValueError(f"the curve interval must be >= 1 gradient step, got {every}")
        self.every = every
        self.steps: list[int] = []
        self.metrics: dict[str, list[float | None]] = {}
        self._sums: dict[str, float | torch.Tensor] = {}
        self._counts: dict[str, int] = {}

    def add(self, step: int, metrics: dict[str, Any]) -> None:
        """The metrics of gradient step ``step`` (1-based); closes a window when ``step`` is a
        multiple of ``every``."""
        for name, value in metrics.items():
            x = _scalar(value)
            if x is None:
                continue
            self._sums[name] = self._sums.get(name, 0.0) + x  # a tensor stays on its device
            self._counts[name] = self._counts.get(name, 0) + 1
        if step % self.every == 0:
            self._close(step)

    def _close(self, step: int) -> None:
        for name in self._sums:
            if name not in self.metrics:  # a metric first seen now: absent from the earlier windows
                self.metrics[name] = [None] * len(self.steps)
        for name, column in self.metrics.items():
            mean = float(self._sums[name]) / self._counts[name] if name in self._sums else None
            column.append(mean if mean is not None and math.isfinite(mean) else None)
        self.steps.append(step)
        self._sums.clear()
        self._counts.clear()

    def curves(self) -> dict:
        """The record's ``curves`` field (the closed windows only)."""
        return {"every": self.every, "step": list(self.steps),
                "metrics": {name: list(column) for name, column in sorted(self.metrics.items())}}

    def state(self) -> dict:
        """For the checkpoint: the closed windows and the open one's sums (plain numbers)."""
        return {**self.curves(), "sums": {k: float(v) for k, v in self._sums.items()}, "counts": dict(self._counts)}

    @classmethod
    def from_state(cls, state: dict) -> "CurveRecorder":
        """A recorder that goes on where ``state`` stopped, at the interval it was started with."""
        rec = cls(int(state["every"]))
        rec.steps = [int(s) for s in state["step"]]
        rec.metrics = {k: list(v) for k, v in state["metrics"].items()}
        rec._sums = dict(state["sums"])
        rec._counts = {k: int(v) for k, v in state["counts"].items()}
        return rec
