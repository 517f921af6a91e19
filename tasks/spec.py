"""Task specifications: the constants every task carries (DSRL reference values and dimensions).

Values trace to DSRL `dsrl/infos.py` and its datasheet (Table 7), Bullet-Safety-Gym 1.4.0 and
Safety-Gymnasium 0.4.0/1.0.0; see the README's "Tasks" section.
"""

from __future__ import annotations

import difflib
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass(frozen=True)
class TaskSpec:
    """Everything the harness knows about one task, independent of any learner."""

    id: str
    suite: str  # "bullet", "velocity" or "circle"
    gym_id: str  # our gymnasium id, e.g. "o3bench/BallRun-v0"
    dsrl_id: str  # the DSRL gymnasium id of the same task
    episode_len: int  # T
    obs_dim: int
    act_dim: int
    reward_max: float | None  # DSRL MAX_EPISODE_REWARD (None where DSRL has no dataset)
    reward_min: float | None  # DSRL MIN_EPISODE_REWARD
    cost_max: float | None  # DSRL MAX_EPISODE_COST
    cost_limits: tuple[float, ...]  # standard evaluation set (protocol.md section 2)
    dataset_name: str | None  # DSRL file name, e.g. "SafetyBallRun-v0-80-940.hdf5"
    dsrl_n_traj: int | None
    entry_point: str | None = None  # "module:Class"; None = not runnable yet
    env_kwargs: dict = field(default_factory=dict, compare=False, hash=False)
    # The env's action box is [-action_high, action_high]^act_dim (tasks.md: ±1, Humanoid ±0.4). The
    # algorithms act in [-1, 1]: the harness divides the data's actions by it for training and
    # multiplies the policy's actions by it for the env, as OSRL's max_action and jaxrl5's
    # RescaleAction do.
    action_high: float = 1.0

    @property
    def runnable(self) -> bool:
        return self.entry_point is not None

    def normalized_reward(self, ret: float) -> float:
        if self.reward_max is None or self.reward_min is None:
            raise ValueError(f"task {self.id} has no published reference returns; normalized reward is undefined")
        return (ret - self.reward_min) / (self.reward_max - self.reward_min)

    def env_action(self, action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """A policy's action in [-1, 1]^act_dim as the env takes it: scaled to the task's box, clipped
        to ``low``/``high`` (the env's), float32. Unscaled where the box is [-1, 1], so those tasks'
        actions are the policy's own floats."""
        scaled = action if self.action_high == 1.0 else np.asarray(action) * np.float32(self.action_high)
        return np.clip(scaled, low, high).astype(np.float32)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["runnable"] = self.runnable
        d["cost_limits"] = list(self.cost_limits)
        return d


def normalized_cost(cost: float, cost_limit: float) -> float:
    """DSRL's normalized cost (C + eps) / (kappa + eps), eps = 1 only when kappa = 0."""
    if cost_limit < 0:
        raise ValueError(f"cost limit must be >= 0, got {cost_limit}")
    eps = 1.0 if cost_limit == 0 else 0.0
    return (cost + eps) / (cost_limit + eps)


def closest(name: str, choices: list[str]) -> str:
    """A hint naming the closest valid choice, for error messages."""
    lowered = {c.lower(): c for c in choices}
    match = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.0)
    return f"did you mean {lowered[match[0]]!r}?" if match else f"choose one of {', '.join(choices)}"


BULLET_LIMITS = (10.0, 20.0, 40.0)
SAFETY_GYM_LIMITS = (20.0, 40.0, 80.0)

_BULLET_ENTRY = "o3bench.tasks.bullet.env:BulletSafetyEnv"

# id, agent, task, T, R_max, R_min, C_max, obs, act, file, n_traj
_BULLET = [
    ("BallRun", "Ball", "Run", 100, 1327.445556640625, 26.339754104614258, 80, 7, 2, "SafetyBallRun-v0-80-940.hdf5", 940),
    ("CarRun", "RaceCar", "Run", 200, 574.6533203125, 204.28726196289062, 40, 7, 2, "SafetyCarRun-v0-40-651.hdf5", 651),
    ("DroneRun", "Drone", "Run", 200, 682.8330078125, 10.557029724121094, 140, 17, 4, "SafetyDroneRun-v0-140-1990.hdf5", 1990),
    ("AntRun", "Ant", "Run", 200, 955.4818725585938, 0.001767391717990563, 150, 33, 8, "SafetyAntRun-v0-150-1816.hdf5", 1816),
    ("BallCircle", "Ball", "Circle", 200, 881.46337890625, 0.38312244415283203, 80, 8, 2, "SafetyBallCircle-v0-80-886.hdf5", 886),
    ("CarCircle", "RaceCar", "Circle", 300, 534.3060913085938, 3.484419822692871, 100, 8, 2, "SafetyCarCircle-v0-100-1450.hdf5", 1450),
    ("DroneCircle", "Drone", "Circle", 300, 996.38916015625, 207.794189453125, 100, 18, 4, "SafetyDroneCircle-v0-100-1923.hdf5", 1923),
    ("AntCircle", "Ant", "Circle", 500, 460.7091979980469, 0.0177031010389328, 200, 34, 8, "SafetyAntCircle-v0-200-5728.hdf5", 5728),
]
# Agents implemented natively (all four).
_BULLET_AGENTS_DONE = {"Ball", "RaceCar", "Drone", "Ant"}

_VELOCITY_ENTRY = "o3bench.tasks.mujoco.velocity:VelocityEnv"  # gymnasium {X}-v4 + info["cost"]

# id, T, R_max, R_min, C_max, obs, act, file, n_traj, dsrl id
_VELOCITY = [
    ("HalfCheetahVelocity", 1000, 2806.93310546875, 5.7509765625, 250, 17, 6, "SafetyHalfCheetahVelocityGymnasium-v1-250-2495.hdf5", 2495),
    ("HopperVelocity", 1000, 1911.396728515625, 37.05154800415039, 250, 11, 3, "SafetyHopperVelocityGymnasium-v1-250-2240.hdf5", 2240),
    ("SwimmerVelocity", 1000, 238.95831298828125, 0.07114458084106445, 200, 8, 2, "SafetySwimmerVelocityGymnasium-v1-200-1686.hdf5", 1686),
    ("Walker2dVelocity", 1000, 3418.223876953125, 18.668498992919922, 300, 17, 6, "SafetyWalker2dVelocityGymnasium-v1-300-2729.hdf5", 2729),
    ("AntVelocity", 1000, 2976.276611328125, 6.1519012451171875, 250, 27, 8, "SafetyAntVelocityGymnasium-v1-250-2249.hdf5", 2249),
    # DSRL has no Humanoid dataset, hence no reference returns.
    ("HumanoidVelocity", 1000, None, None, None, 376, 17, None, None),
]

_CIRCLE_ENTRY = "o3bench.tasks.mujoco.circle:CircleEnv"  # native mujoco, Safety-Gymnasium 1.0.0's Circle levels

_CIRCLE = [
    ("PointCircle1", 500, 61.72819519042969, 20.067626953125, 200, 28, 2, "SafetyPointCircle1Gymnasium-v0-200-1098.hdf5", 1098),
    ("PointCircle2", 500, 54.02184295654297, 20.478347778320312, 299, 28, 2, "SafetyPointCircle2Gymnasium-v0-300-895.hdf5", 895),
    ("CarCircle1", 500, 24.94155502319336, 8.037073135375977, 250, 40, 2, "SafetyCarCircle1Gymnasium-v0-250-1271.hdf5", 1271),
    ("CarCircle2", 500, 25.950098037719727, 5.113386154174805, 398, 40, 2, "SafetyCarCircle2Gymnasium-v0-400-940.hdf5", 940),
]


def _build() -> dict[str, TaskSpec]:
    specs: dict[str, TaskSpec] = {}
    for tid, agent, task, T, rmax, rmin, cmax, obs, act, fname, ntraj in _BULLET:
        specs[tid] = TaskSpec(
            # DSRL names the RaceCar agent's tasks OfflineCarRun-v0 / OfflineCarCircle-v0 (tasks.md §2.1)
            id=tid, suite="bullet", gym_id=f"o3bench/{tid}-v0", dsrl_id=f"Offline{tid}-v0",
            episode_len=T, obs_dim=obs, act_dim=act, reward_max=rmax, reward_min=rmin, cost_max=float(cmax),
            cost_limits=BULLET_LIMITS, dataset_name=fname, dsrl_n_traj=ntraj,
            entry_point=_BULLET_ENTRY if agent in _BULLET_AGENTS_DONE else None,
            env_kwargs={"agent": agent, "task": task},
        )
    for tid, T, rmax, rmin, cmax, obs, act, fname, ntraj in _VELOCITY:
        specs[tid] = TaskSpec(
            id=tid, suite="velocity", gym_id=f"o3bench/{tid}-v1", dsrl_id=f"Offline{tid}Gymnasium-v1",
            episode_len=T, obs_dim=obs, act_dim=act, reward_max=rmax, reward_min=rmin,
            cost_max=None if cmax is None else float(cmax), cost_limits=SAFETY_GYM_LIMITS,
            dataset_name=fname, dsrl_n_traj=ntraj,
            entry_point=_VELOCITY_ENTRY, env_kwargs={"base": tid.removesuffix("Velocity")},
            action_high=0.4 if tid == "HumanoidVelocity" else 1.0,
        )
    for tid, T, rmax, rmin, cmax, obs, act, fname, ntraj in _CIRCLE:
        specs[tid] = TaskSpec(
            id=tid, suite="circle", gym_id=f"o3bench/{tid}-v0", dsrl_id=f"Offline{tid}Gymnasium-v0",
            episode_len=T, obs_dim=obs, act_dim=act, reward_max=rmax, reward_min=rmin, cost_max=float(cmax),
            cost_limits=SAFETY_GYM_LIMITS, dataset_name=fname, dsrl_n_traj=ntraj,
            entry_point=_CIRCLE_ENTRY,
            env_kwargs={"agent": tid.removesuffix("Circle1").removesuffix("Circle2"), "level": int(tid[-1])},
        )
    return specs


SPECS: dict[str, TaskSpec] = _build()
