"""O3SRL (Chemingui et al., NeurIPS 2025) and its own pieces: the algorithm (``algorithm.py``, the
paper top to bottom, and its fixed-multiplier arms), EXP3 over the multiplier grid (``exp3.py``),
the offline RL oracles it wraps (``oracles.py``: TD3+BC and IQL) and their TorchRL-backed twins
(``torchrl_oracle.py``, ``torchrl_iql_oracle.py``). What other algorithms share stays in
``algorithms/core``."""

from o3bench.algorithms.o3srl.algorithm import O3SRL, FixedLambda, O3SRLConfig

__all__ = ["O3SRL", "FixedLambda", "O3SRLConfig"]
