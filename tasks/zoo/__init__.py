"""Behaviour-policy zoo: PPO with a PID-Lagrangian cost wrapper under a cost-limit schedule.

DSRL trained its behaviour agents with TRPO-Lagrangian (FSRL; PID gains (0.05, 0.005, 0.1),
rescaled advantages) while the episode cost limit moved linearly from ``cost_start`` to
``cost_end``, and kept trajectories from every stage of training, so its datasets span the
reward-cost plane. The zoo does the same with stable-baselines3 PPO (or SAC, per member, where PPO
is too sample-hungry for this machine) and keeps policy checkpoints along the way. Checkpoints are policy weights only (``.npz``, loaded with ``allow_pickle=False``;
members trained on normalized observations also hold the normalizer's mean, std and clip) plus a
JSON manifest that records each member's schedule and PPO recipe, committed under
``tasks/zoo/<Task>/``.

The package, one job a module: ``schedule`` (each task's schedule, the recipe and its parser),
``lagrangian`` (the cost wrappers and the PID multiplier), ``policy`` (the numpy policy the dataset
builder rolls out), ``members`` (manifest, locks, the member lifecycle) and ``training`` (one
member's SB3 training loop, resume and fork). The task folders beside them are the zoo itself.
"""

from o3bench.tasks.zoo.lagrangian import LagrangianCostWrapper, PIDLagrangian, ScaledActionWrapper
from o3bench.tasks.zoo.members import (MANIFEST, ZOO_DIR, finish_member, load_manifest, load_zoo, member_status,
                                       request_stop)
from o3bench.tasks.zoo.policy import ZooPolicy, evaluate_policy
from o3bench.tasks.zoo.schedule import LEARNERS, LEGACY_RECIPE, SCHEDULES, ZooSchedule, parse_recipe
from o3bench.tasks.zoo.training import make_learner, train_zoo

__all__ = ["ZOO_DIR", "MANIFEST", "ZooSchedule", "LEGACY_RECIPE", "LEARNERS", "SCHEDULES", "parse_recipe",
           "ScaledActionWrapper", "LagrangianCostWrapper", "PIDLagrangian", "ZooPolicy", "evaluate_policy",
           "load_manifest", "load_zoo", "member_status", "finish_member", "request_stop", "make_learner", "train_zoo"]
