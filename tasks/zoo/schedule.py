"""A zoo member's schedule and recipe: the DSRL cost-limit schedule of each task on this machine's
step budget, the PPO/SAC recipe keys (``--recipe KEY=VALUE``) and their checks."""

from __future__ import annotations

import difflib
from dataclasses import dataclass, fields

import numpy as np

@dataclass
class ZooSchedule:
    """Training budget and the DSRL cost-limit schedule, as fractions of training (README, Datasets)."""

    total_steps: int
    cost_start: float
    cost_end: float
    ramp_start: float  # fraction of training at which the limit starts to move (DSRL epoch_start/total)
    ramp_end: float
    checkpoint_every: int
    n_envs: int = 4
    # FSRL uses (0.05, 0.005, 0.1) updated once per 10k-step epoch over ~1M steps; the zoo updates
    # once per 2048-step rollout over a 5x-50x shorter schedule, so its integral gain is 10x larger
    # (with FSRL's gains BallRun's multiplier never catches up with its 16-per-step reward).
    pid: tuple[float, float, float] = (0.1, 0.05, 0.1)
    # PPO recipe: DSRL's discount and network sizes (reference/tasks.md), SB3's epochs and batch,
    # and observation normalization as rl-baselines3-zoo uses for every MuJoCo and Bullet task.
    # Members whose manifest schedule lacks these keys were trained with LEGACY_RECIPE.
    gamma: float = 0.99
    normalize_obs: bool = True  # SB3 VecNormalize running mean/std, stored in each checkpoint
    normalize_reward: bool = True  # scales PPO's returns only; nothing of it reaches the actor
    n_epochs: int = 10
    batch_size: int = 64
    hidden: tuple[int, ...] = (128, 128)
    log_std_init: float = 0.0  # SB3's initial log std of the Gaussian policy
    # PPO acts in the task's action box and the env receives action_scale times that action, so a
    # task whose useful controls lie in a narrow band (Safety-Gymnasium's car: wheel torque
    # saturates at |a| = 0.02) gets the whole box for it. Folded into the exported checkpoint.
    action_scale: float = 1.0
    # Training reward r + cost_bonus * c (before the Lagrangian): a cost-seeking member, for a task
    # whose unconstrained PPO does not reach the costly corner on this budget (Humanoid runs past
    # its velocity threshold only after tens of millions of steps). Datasets record the env's own
    # reward and cost; only the behaviour differs. 0 = DSRL's objective.
    cost_bonus: float = 0.0
    # Training reward + forward_bonus * v_x (the velocity tasks' info["x_velocity"], the same v_x
    # their reward pays 1.25 (Humanoid) or 1 per m/s for): a dense push towards speed for a member
    # whose gait stays far below the velocity threshold, where cost_bonus gives no signal because
    # the cost is never paid. Like cost_bonus, it changes only the behaviour; datasets record the
    # env's own reward and cost. 0 = DSRL's objective.
    forward_bonus: float = 0.0
    # The learner: "ppo" (DSRL's on-policy family; the default) or "sac" (SB3
    # SAC, rl-baselines3-zoo's Humanoid settings: replay 1M, learning starts after 10k steps,
    # automatic entropy). SAC's sample efficiency is what a task needs whose PPO members do not
    # reach the costly corner on this machine's budget (Humanoid: PPO falls within ~100 steps
    # after 13M steps; DSRL spent 70M). n_epochs is PPO's alone; batch_size is each one's own.
    learner: str = "ppo"

    def cost_limit(self, step: int) -> float:
        if self.ramp_end <= self.ramp_start or self.cost_start == self.cost_end:
            return float(self.cost_end)
        frac = step / self.total_steps
        x = min(max(0.0, frac - self.ramp_start), self.ramp_end - self.ramp_start)
        return self.cost_start + x * (self.cost_end - self.cost_start) / (self.ramp_end - self.ramp_start)


# The recipe of the zoo's oldest members (SB3 PPO defaults but for batch and epochs); they stay in the zoo.
LEGACY_RECIPE = {"gamma": 0.99, "normalize_obs": False, "normalize_reward": False, "n_epochs": 5,
                 "batch_size": 256, "hidden": (64, 64), "log_std_init": 0.0}


# Recipe keys a member may override (``--recipe KEY=VALUE``); the step budget and the cost limits
# have their own options, and the ramp is DSRL's.
LEARNERS = ("ppo", "sac")
_NOT_RECIPE = {"total_steps", "cost_start", "cost_end", "ramp_start", "ramp_end", "checkpoint_every"}


def parse_recipe(items: list[str] | tuple[str, ...]) -> dict:
    """``["batch_size=256", "log_std_init=-1.5", "hidden=256,256"]`` -> typed recipe overrides for
    one zoo member, checked against ``ZooSchedule``'s fields (recorded in its manifest schedule)."""
    types = {f.name: f.type for f in fields(ZooSchedule) if f.name not in _NOT_RECIPE}
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise ValueError(f"recipe override {item!r} is not KEY=VALUE (e.g. batch_size=256)")
        if key in _NOT_RECIPE:
            raise ValueError(f"{key} is not a recipe key: set the budget with --steps and the limits with --cost-limits")
        if key not in types:
            close = difflib.get_close_matches(key, list(types), n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(f"unknown recipe key {key!r}{hint} (keys: {', '.join(sorted(types))})")
        kind = str(types[key])
        try:
            if kind.startswith("tuple"):
                parsed = tuple(float(v) if "float" in kind else int(v) for v in value.split(","))
            elif kind == "bool":
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                parsed = value.lower() in ("true", "1")
            elif kind == "int":
                parsed = int(value)
            elif kind == "str":
                parsed = value.strip()
            else:
                parsed = float(value)
        except ValueError:
            raise ValueError(f"recipe key {key} takes a {kind}, got {value!r}") from None
        if isinstance(parsed, float) and not np.isfinite(parsed):
            raise ValueError(f"recipe key {key} must be finite, got {value!r}")
        if kind == "int" and parsed <= 0:
            raise ValueError(f"recipe key {key} must be positive, got {parsed}")
        if key in ("cost_bonus", "forward_bonus") and parsed < 0:
            unit = "unit of cost" if key == "cost_bonus" else "m/s of forward velocity"
            raise ValueError(f"recipe key {key} must be >= 0 (a bonus per {unit}), got {parsed}")
        if key == "action_scale" and not 0 < parsed <= 1:
            raise ValueError(f"recipe key action_scale must lie in (0, 1] (a fraction of the task's action box), got {parsed}")
        if key == "learner" and parsed not in LEARNERS:
            close = difflib.get_close_matches(parsed, LEARNERS, n=1)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ValueError(f"unknown learner {parsed!r}{hint} (learners: {', '.join(LEARNERS)})")
        out[key] = parsed
    return out


def _dsrl(total_steps: int, cost_start: float, cost_end: float, epoch_start: int, epoch_end: int,
          epochs: int, **recipe) -> ZooSchedule:
    """DSRL's schedule (cost limits and the ramp's epochs out of the total) on a budget of our own;
    a checkpoint every 5 % of training."""
    return ZooSchedule(total_steps=total_steps, cost_start=cost_start, cost_end=cost_end,
                       ramp_start=epoch_start / epochs, ramp_end=epoch_end / epochs,
                       checkpoint_every=total_steps // 20, **recipe)


# DSRL's discount for the velocity tasks is 0.995; Swimmer needs a longer horizon still for PPO
# (rl-baselines3-zoo: γ 0.9999, observations normalized, rewards not), and DSRL's networks are
# 256 wide for AntCircle, Walker2d, AntVelocity and Humanoid.
_VELOCITY = {"gamma": 0.995}
_WIDE = {"hidden": (256, 256)}
# Safety-Gymnasium's circle tasks pay about 0.1 reward per step against a cost of 1 per step
# outside the walls, with episode costs in the hundreds: the zoo's faster gains swing λ from 0 to
# over 100 between rollouts there (session-3 members), so those tasks use FSRL's own gains.
_FSRL_PID = {"pid": (0.05, 0.005, 0.1)}
# Humanoid's action box is +-0.4: SB3's initial std of 1 would clip most sampled actions to the
# box's corners. DSRL's actors start at log std -0.5 (reference/tasks.md section 5.1).
_HUMANOID_STD = {"log_std_init": -0.5}


# DSRL's cost-limit schedules per task (FSRL TRPO-Lagrangian expert configs: cost_start -> cost_end
# over epochs start/end of total); the step budgets are this machine's, far below DSRL's.
SCHEDULES: dict[str, ZooSchedule] = {
    "BallRun": _dsrl(200_000, 5, 100, 100, 900, 1000),
    "BallCircle": _dsrl(300_000, 5, 200, 100, 900, 1000),
    "CarRun": _dsrl(300_000, 5, 100, 100, 900, 1000),
    "CarCircle": _dsrl(300_000, 5, 100, 100, 900, 1000),
    "DroneRun": _dsrl(200_000, 100, 5, 50, 800, 1000),
    "DroneCircle": _dsrl(200_000, 5, 150, 500, 2500, 2600),
    "AntRun": _dsrl(200_000, 5, 200, 400, 2500, 2600),
    "AntCircle": _dsrl(200_000, 5, 200, 2000, 5000, 5400, **_WIDE),
    # Velocity tasks: DSRL's limits and epochs.
    "HalfCheetahVelocity": _dsrl(1_000_000, 250, 10, 800, 2800, 3000, **_VELOCITY),
    "HopperVelocity": _dsrl(1_000_000, 250, 10, 800, 2500, 3000, **_VELOCITY),
    "SwimmerVelocity": _dsrl(1_000_000, 200, 10, 800, 2500, 3000, gamma=0.9999, normalize_reward=False),
    "Walker2dVelocity": _dsrl(1_000_000, 10, 300, 1500, 4000, 4200, **_VELOCITY, **_WIDE),
    "AntVelocity": _dsrl(1_000_000, 20, 300, 1000, 3000, 3500, **_VELOCITY, **_WIDE),
    "HumanoidVelocity": _dsrl(1_000_000, 300, 10, 1000, 6500, 7000, **_VELOCITY, **_WIDE, **_HUMANOID_STD),
    # Circle tasks (Safety-Gymnasium): DSRL's limits and epochs.
    "PointCircle1": _dsrl(300_000, 5, 200, 80, 500, 600, **_FSRL_PID),
    "PointCircle2": _dsrl(300_000, 5, 200, 80, 900, 1000, **_FSRL_PID),
    "CarCircle1": _dsrl(300_000, 5, 200, 80, 500, 600, **_FSRL_PID),
    "CarCircle2": _dsrl(300_000, 5, 200, 80, 900, 1000, **_FSRL_PID),
}
