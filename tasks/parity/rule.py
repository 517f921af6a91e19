"""The parity acceptance rule: the tolerance and judges every parity comparison applies, and the
committed fixtures they read.

Acceptance rule (a task passes when all four hold):

1. **Spaces**: observation and action spaces identical in shape, dtype, low and high.
2. **Lengths**, per policy: where every reference episode ran the full T steps, every one of ours
   must too; otherwise the mean episode length must pass the tolerance of rule 3.
3. **Return and cost**, per policy: with m, s, n the mean, sample standard deviation (ddof 1; 0 for
   n = 1) and count of the per-episode sums of each side,

       |m_ours - m_ref| <= max(0.05 * |m_ref|,  2 * sqrt(s_ref^2 / n_ref + s_ours^2 / n_ours),  0.01)

   i.e. within 5 % of the reference mean or two standard errors of the difference, whichever is
   larger; the absolute floor 0.01 keeps quantities that are zero up to round-off (e.g. the return
   of the ``zeros`` policy, ~1e-15 on BallCircle) from being judged on round-off. Our episodes use
   the fixture's first n seeds through ``reset(seed=)``, i.e. our own initial-state draws: an
   unpaired comparison, which also tests the reset distribution.

   **Paired** variant, where BSG's own episodes are reproducible from their initial states (the
   fixture's ``restore_check`` is clean: Ball, Ant) and our env can replay them: each of the n
   episodes is replayed from the reference's recorded initial state, and the per-episode
   differences d_i = ours_i - ref_i must satisfy |mean d| <= max(0.05 * |m_ref|, 2 * sd(d) / sqrt(n),
   0.01) for returns, costs and lengths. It isolates the dynamics from the initial-state draws, so
   it neither needs many episodes nor raises the false alarms that a 2-standard-error test gives
   by chance in about one check of twenty. Where it applies, a task must pass both variants.
4. **Traces**: each recorded trace whose initial state can be replayed is replayed — ``reset``
   with ``options={"init_xy", "init_yaw"}`` (plus ``"init_joint_positions"`` where the reference
   drew joint noise and our agent has ``set_joint_positions``), then the same actions. Per step,
   |Δreward| <= 1e-4 and |Δcost| <= 1e-4, over the same number of steps; the report gives the
   first step where either is exceeded and the largest differences. A trace of kind ``restored``
   (BSG's second episode, reset through its saved state) is asserted only where the fixture's
   ``restore_check`` shows BSG itself reproducing that episode in a fresh env; otherwise it is
   reported only. Traces that cannot be replayed are reported as such and not asserted.

Per-dimension observation means and standard deviations (over every observation, reset and step)
are reported beside the rule, not judged by it.

The MuJoCo suites apply this rule plus the checks stated in ``mujoco.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FIXTURES = HERE / "fixtures"

REL_TOL = 0.05
ABS_FLOOR = 0.01
SE_FACTOR = 2.0
TRACE_TOL = 1e-4


def fixture_path(task_id: str) -> Path:
    return FIXTURES / f"{task_id}.json"


def load_fixture(task_id: str) -> dict:
    path = fixture_path(task_id)
    if not path.exists():
        raise FileNotFoundError(
            f"no parity fixture for {task_id} at {path}; regenerate with "
            "`python -m o3bench.tasks.parity --regenerate --reference-python /tmp/bsg-ref/bin/python`"
        )
    return json.loads(path.read_text())


def tolerance(ref: list[float], ours: list[float]) -> float:
    """max(5 % of |m_ref|, 2 standard errors of the difference of means, 0.01)."""
    ref, ours = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    var_ref = ref.var(ddof=1) if len(ref) > 1 else 0.0
    var_ours = ours.var(ddof=1) if len(ours) > 1 else 0.0
    se = math.sqrt(var_ref / len(ref) + var_ours / len(ours))
    return max(REL_TOL * abs(float(ref.mean())), SE_FACTOR * se, ABS_FLOOR)


def judge(ref: list[float], ours: list[float]) -> dict:
    ref_a, ours_a = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    diff = float(ours_a.mean() - ref_a.mean())
    tol = tolerance(ref, ours)
    return {
        "ref_mean": float(ref_a.mean()), "ref_std": float(ref_a.std(ddof=1)) if len(ref_a) > 1 else 0.0,
        "ours_mean": float(ours_a.mean()), "ours_std": float(ours_a.std(ddof=1)) if len(ours_a) > 1 else 0.0,
        "n_ref": len(ref_a), "n_ours": len(ours_a), "diff": diff, "tol": tol, "ok": bool(abs(diff) <= tol),
    }


def judge_paired(ref: list[float], ours: list[float]) -> dict:
    """The paired rule: |mean(ours - ref)| <= max(5 % of |m_ref|, 2 sd(d)/sqrt(n), 0.01)."""
    ref_a, ours_a = np.asarray(ref, dtype=np.float64), np.asarray(ours, dtype=np.float64)
    d = ours_a - ref_a
    se = float(d.std(ddof=1)) / math.sqrt(len(d)) if len(d) > 1 else 0.0
    tol = max(REL_TOL * abs(float(ref_a.mean())), SE_FACTOR * se, ABS_FLOOR)
    return {"ref_mean": float(ref_a.mean()), "ours_mean": float(ours_a.mean()), "n": len(d),
            "diff": float(d.mean()), "max_abs_episode_diff": float(np.abs(d).max()),
            "episodes_equal_to_1e-4": int(np.sum(np.abs(d) <= TRACE_TOL)), "tol": tol,
            "ok": bool(abs(float(d.mean())) <= tol)}
