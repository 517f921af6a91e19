"""Algorithm registry: name -> "module:Class", imported lazily; unknown names suggest the closest.

Adding an algorithm: write ``algorithms/<name>.py`` with a Config dataclass and an ``Algorithm``
subclass, then add one line here (see the README, "Adding an algorithm").
"""

from __future__ import annotations

import importlib

from o3bench.algorithms.base import Algorithm, BudgetState, TaskContext, config_hash, config_help, make_config
from o3bench.tasks.spec import closest

REGISTRY: dict[str, str] = {
    "o3srl": "o3bench.algorithms.o3srl:O3SRL",
    "fixed_lambda": "o3bench.algorithms.o3srl:FixedLambda",
    "bc_all": "o3bench.algorithms.bc:BCAll",
    "bc_safe": "o3bench.algorithms.bc:BCSafe",
    "bcq_lag": "o3bench.algorithms.bcq_lag:BCQLag",
    "fisor": "o3bench.algorithms.fisor:FISOR",
    "ccac": "o3bench.algorithms.ccac:CCAC",
    "caps": "o3bench.algorithms.caps:CAPS",
    "caps_sac": "o3bench.algorithms.caps:CAPSSAC",
    "le2019": "o3bench.algorithms.le2019:Le2019",
}

DESCRIPTIONS = {
    "o3srl": "O3SRL (NeurIPS 2025): EXP3 over K Lagrange multipliers around a TD3+BC oracle",
    "fixed_lambda": "O3SRL's oracle with one fixed multiplier (arm fixed_arm of the grid) for the whole run",
    "bc_all": "behaviour cloning on every transition (OSRL BC-All)",
    "bc_safe": "behaviour cloning on trajectories with cost <= limit (OSRL BC-Safe)",
    "bcq_lag": "BCQ-Lag (OSRL): VAE + perturbation actor, double-Q reward and cost critics, PID Lagrangian",
    "fisor": "FISOR (ICLR 2024): feasibility critic by reachability + feasibility-weighted diffusion policy; one model for every limit",
    "ccac": "CCAC (ICLR 2025): actor, critics, CVAE and OOD classifier conditioned on the remaining budget; "
            "one model for every limit",
    "caps": "CAPS(IQL) (AAAI 2025): multi-head IQL actor trained once, switches heads on the budget left",
    "caps_sac": "CAPS(SAC+BC) (AAAI 2025): multi-head SAC+BC actor trained once, switches heads on the budget left",
    "le2019": "Le, Voloshin & Yue (ICML 2019): best responses by O3SRL's oracle, FQE of V_r and V_c, "
              "exponentiated gradient on lambda, duality-gap stop; the mixture of the rounds' policies",
}


class UnknownAlgorithmError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def get(name: str) -> type[Algorithm]:
    if name not in REGISTRY:
        raise UnknownAlgorithmError(f"unknown algorithm {name!r}: {closest(name, list(REGISTRY))}")
    module, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def names() -> list[str]:
    return list(REGISTRY)


__all__ = ["get", "names", "REGISTRY", "Algorithm", "TaskContext", "BudgetState", "make_config", "config_hash",
           "config_help", "UnknownAlgorithmError"]
