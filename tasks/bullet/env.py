"""The native Bullet safety env: one agent, one world, one task, under gymnasium 1.x.

Follows Bullet-Safety-Gym 1.4.0's step and reset sequence; unlike it, ``reset(seed=)`` is honoured
(all randomness comes from ``self.np_random``).
"""

from __future__ import annotations

import contextlib
import os
import sys

import gymnasium as gym
import numpy as np
import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

from o3bench.tasks.bullet.agents import AGENTS
from o3bench.tasks.bullet.goals import GOALS
from o3bench.tasks.bullet.worlds import WORLDS

# (time_step, frame_skip) per task; Drone Run uses frame_skip 2 (BSG 1.4.0).
PHYSICS = {"Run": (1.0 / 120.0, 4), "Circle": (1.0 / 60.0, 6)}
DRONE_RUN_FRAME_SKIP = 2


@contextlib.contextmanager
def _silenced_stdout():
    """pybullet's C core prints "argv[0]=" on every connect; keep it out of the CLI's stdout."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)


class BulletSafetyEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, agent: str = "Ball", task: str = "Run", render_mode: str | None = None,
                 render_size: tuple[int, int] = (320, 240)) -> None:
        if agent not in AGENTS:
            raise ValueError(f"unknown Bullet agent {agent!r}; implemented: {', '.join(AGENTS)}")
        if task not in GOALS:
            raise ValueError(f"unknown Bullet task {task!r}; choose one of {', '.join(GOALS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.render_size = render_size
        with _silenced_stdout():
            self.p = BulletClient(connection_mode=pb.DIRECT)
        time_step, frame_skip = PHYSICS[task]
        if agent == "Drone" and task == "Run":
            frame_skip = DRONE_RUN_FRAME_SKIP
        self.frame_skip = frame_skip
        self.dt = time_step * frame_skip
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        self.agent_cls, self.goal_cls = AGENTS[agent], GOALS[task]
        self._build()
        obs_dim = self.agent.obs_dim + self.task.obs_dim
        self.observation_space = gym.spaces.Box(-1000.0, 1000.0, shape=(obs_dim,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.agent.act_dim,), dtype=np.float32)

    def _build(self) -> None:
        """A fresh simulation. BSG restores a saved state instead, but pybullet keeps contact
        manifolds across restoreState, so its resets are not reproducible; rebuilding is."""
        self.p.resetSimulation()
        self.p.setGravity(0, 0, -9.81)
        self.p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSubSteps=self.frame_skip, numSolverIterations=5,
            deterministicOverlappingPairs=1,
        )
        self.p.setDefaultContactERP(0.9)
        self.world = WORLDS[self.goal_cls.world](self.p)
        # Visual shapes only when rendering: they never touch the physics, and the racecar's meshes
        # would dominate the reset cost.
        self.agent = self.agent_cls(self.p, ground=self.world["ground"], visual=self.render_mode is not None)
        self.task = self.goal_cls(self.agent)
        self._fresh = True

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.agent.observation(), self.task.observation()]).astype(np.float64)

    RESET_OPTIONS = ("init_xy", "init_yaw", "init_joint_positions")

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset as BSG does. ``options`` may replay a given initial state (used by the parity tool,
        ``tasks/parity``, to start from the reference's recorded state); all keys are optional:

        - ``init_xy``: the agent's base (x, y); z stays as the task placed it;
        - ``init_yaw``: the agent's base yaw (rad), roll = pitch = 0;
        - ``init_joint_positions``: motor positions in BSG's motor order, for agents that define
          ``set_joint_positions(q)`` (a ValueError otherwise).

        The usual draws still happen first (the same ``np_random`` stream is consumed), then the
        overrides are applied and the task's reference quantities (Run's potential) re-taken, all
        before the reset's physics step. Without options the behaviour is unchanged.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(self.RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; supported: {', '.join(self.RESET_OPTIONS)}")
        if not self._fresh:
            self._build()
        self._fresh = False
        self.agent.specific_reset(self.np_random)
        self.task.specific_reset(self.np_random)
        if options:
            self._override_initial_state(options)
        self.p.stepSimulation()  # BSG takes one physics step (no action) before the first observation
        return self._obs(), {}

    def _override_initial_state(self, options: dict) -> None:
        if "init_joint_positions" in options:
            setter = getattr(self.agent, "set_joint_positions", None)
            if setter is None:
                raise ValueError(f"agent {self.agent.name} cannot replay init_joint_positions")
            setter(np.asarray(options["init_joint_positions"], dtype=np.float64))
        if "init_xy" in options or "init_yaw" in options:
            pos, quat = self.p.getBasePositionAndOrientation(self.agent.body)
            xy = np.asarray(options.get("init_xy", pos[:2]), dtype=np.float64).reshape(2)
            yaw = float(options.get("init_yaw", self.p.getEulerFromQuaternion(quat)[2]))
            self.agent.set_pose((float(xy[0]), float(xy[1]), float(pos[2])), yaw)
        if hasattr(self.task, "potential"):  # Run: the potential is taken at the initial position
            self.task.potential = self.task._potential()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        self.agent.apply_action(action)
        self.p.stepSimulation()
        self.agent.post_step()  # ground contacts, before reward and cost
        reward = self.task.reward()
        cost, info = self.task.cost()
        info["cost"] = cost
        terminated = not self.agent.alive()
        return self._obs(), float(reward), terminated, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        width, height = self.render_size
        target = self.agent.position().tolist()
        view = self.p.computeViewMatrixFromYawPitchRoll(target, 6.0, 30.0, -35.0, 0.0, 2)
        proj = self.p.computeProjectionMatrixFOV(60.0, width / height, 0.1, 100.0)
        _, _, rgba, _, _ = self.p.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    def close(self) -> None:
        if getattr(self, "p", None) is not None:
            try:
                self.p.disconnect()
            except pb.error:
                pass
            self.p = None
